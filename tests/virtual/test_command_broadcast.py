"""All-vehicle commands as broadcasts (docs/radio-model.md §11): the packets against the firmware's layout, the
virtual radio delivering one broadcast to every Crazyflie of its channel (each repeat counted), the repeater, and
the streamer choosing broadcast only where a whole radio gets the same manoeuvre."""

from __future__ import annotations

import struct
import threading
import time

import pytest

from cfswarm.deploy.config import ConfigError, parse_config
from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.broadcast import (
    CommandRepeat,
    CommandRepeater,
    RadioCommands,
    UdpBroadcaster,
    encode_keep_alive,
    encode_land,
    encode_stop,
    encode_takeoff,
    send_repeated,
)
from cfswarm.deploy.station.streaming import Setpoint, SetpointKind, SetpointStreamer
from cfswarm.deploy.virtual import VirtualSwarm

RADIO = "radio://0/80/2M"
NOTIFY = bytes.fromhex("7d" + "00" + "00000000")  # p7/c1: notify-setpoint-stop, valid 0 ms


def test_takeoff_and_land_are_the_notify_then_the_high_level_command_with_group_mask_0():
    # F crtp_commander_high_level.c struct data_takeoff_2 / data_land_2: {u8 groupMask; float height; float yaw;
    # bool useCurrentYaw; float duration}, after the command byte (7 takeoff 2, 8 land 2), on p8/c0.
    takeoff = encode_takeoff(0.5, 2.0)
    assert takeoff[0] == NOTIFY
    assert takeoff[1] == bytes((0x8C, 7, 0)) + struct.pack("<f", 0.5) + bytes(4) + b"\x00" + struct.pack("<f", 2.0)
    land = encode_land(2.5)
    assert land[0] == NOTIFY
    assert land[1].hex() == "8c" + "08" + "00" + "00000000" + "00000000" + "00" + struct.pack("<f", 2.5).hex()
    assert all(len(p) <= 31 for p in takeoff + land)


def test_stop_and_keep_alive_are_the_firmware_commands():
    # HL stop (mask 0), the stop setpoint, the hand-over to the stopped planner
    assert encode_stop() == [bytes.fromhex("8c0300"), bytes.fromhex("7c00"), NOTIFY]
    assert encode_keep_alive() == [bytes.fromhex("9d04")]  # supervisor p9/c1 CMD_EMERGENCY_STOP_WATCHDOG


def test_a_non_finite_takeoff_is_refused_before_anything_is_sent():
    with pytest.raises(LinkError, match="height"):
        encode_takeoff(float("nan"), 2.0)


def test_the_repeater_sends_each_command_the_given_times_in_order_without_holding_the_caller():
    sent: list[bytes] = []
    repeater = CommandRepeater(RADIO, lambda packets, repeat: send_repeated(sent.extend, packets, repeat))
    started = time.monotonic()
    repeater.send([b"a", b"b"], CommandRepeat(repeats=3, interval_s=0.01))
    repeater.send([b"c"], CommandRepeat(repeats=2, interval_s=0.0))
    assert time.monotonic() - started < 0.01  # the caller (the tick) never waits for the repeats
    repeater.close()  # what is queued still goes out
    assert sent == [b"a", b"b"] * 3 + [b"c"] * 2
    assert repeater.sent == 2 and repeater.errors == 0


def _swarm(count: int = 4):
    names = [f"cf{k}" for k in range(count)]
    return VirtualSwarm(
        count=count, base_port=0, body_names=names, radios=[RADIO] * count, radio_ids=list(range(count))
    )


def test_one_broadcast_takes_off_lands_and_stops_every_crazyflie_of_the_radio_and_counts_its_repeats():
    repeat = CommandRepeat(repeats=15, interval_s=0.001)
    with _swarm() as swarm:
        broadcaster = UdpBroadcaster(RADIO, swarm.broadcast_uris[RADIO])
        try:
            broadcaster.send_command(encode_takeoff(0.3, 0.5), repeat)
            assert swarm.wait_until(lambda: all(cf.true_position[2] > 0.2 for cf in swarm.crazyflies), 3.0)
            broadcaster.send_command(encode_land(0.5), repeat)
            assert swarm.wait_until(lambda: all(cf.true_position[2] < 0.05 for cf in swarm.crazyflies), 3.0)
            broadcaster.send_command(encode_stop(), repeat)
            sent = (len(encode_takeoff(0.3, 0.5)) + len(encode_land(0.5)) + len(encode_stop())) * 15
            assert sent == (2 + 2 + 3) * 15
            assert swarm.wait_until(lambda: swarm.radio_stats()[0]["command_broadcasts"] == sent, 2.0)
        finally:
            broadcaster.close()
        stats = swarm.radio_stats()[0]
        assert stats["broadcasts"] == sent and stats["dropped_broadcasts"] == 0
        assert all(cf.stats.broadcasts == sent for cf in swarm.crazyflies)  # each repeat reached every one
        assert not any(cf.high_level.active for cf in swarm.crazyflies)
        assert not any(cf.is_locked for cf in swarm.crazyflies)  # a stop is no emergency stop: no reboot needed


@pytest.mark.parametrize("packet", ["9d03", "6d03"], ids=["supervisor", "localization"])
def test_an_emergency_stop_broadcast_locks_every_crazyflie(packet):
    with _swarm(3) as swarm:
        broadcaster = UdpBroadcaster(RADIO, swarm.broadcast_uris[RADIO])
        try:
            broadcaster.send_command([bytes.fromhex(packet)], CommandRepeat(repeats=2, interval_s=0.0))
            assert swarm.wait_until(lambda: all(cf.is_locked for cf in swarm.crazyflies), 2.0)
        finally:
            broadcaster.close()


def test_the_broadcast_keep_alive_feeds_every_watchdog_once_the_station_beats():
    with _swarm(3) as swarm:
        broadcaster = UdpBroadcaster(RADIO, swarm.broadcast_uris[RADIO])
        commands = RadioCommands({RADIO: [0, 1, 2]}, {RADIO: broadcaster}, CommandRepeat(2, 0.0), keep_alive=True)
        try:
            time.sleep(0.3)
            assert commands.sent[RADIO] == 0  # no heartbeat yet: nothing armed
            commands.heartbeat()
            assert swarm.wait_until(
                lambda: all(cf.supervisor.emergency_watchdog_deadline < float("inf") for cf in swarm.crazyflies), 2.0
            )
        finally:
            commands.close()
            broadcaster.close()
        assert commands.sent[RADIO] >= 1


class FakeLink:
    def __init__(self, name: str):
        self.name = name
        self.calls: list[tuple] = []

    def takeoff(self, height_m, duration_s, broadcast=False):
        self.calls.append(("takeoff", height_m, duration_s, broadcast))

    def land(self, duration_s, broadcast=False):
        self.calls.append(("land", duration_s, broadcast))

    def stop(self, broadcast=False):
        self.calls.append(("stop", broadcast))

    def keep_alive(self):
        self.calls.append(("keep_alive",))


class FakeBroadcaster:
    def __init__(self):
        self.commands: list[list[bytes]] = []
        self.lock = threading.Lock()

    def send_command(self, packets, repeat):
        self.commands.append(list(packets))


def test_the_streamer_broadcasts_only_what_a_whole_radio_gets_alike():
    links = [FakeLink(f"cf{k}") for k in range(5)]
    a, b = FakeBroadcaster(), FakeBroadcaster()
    commands = RadioCommands({"A": [0, 1, 2], "B": [3, 4]}, {"A": a, "B": b}, CommandRepeat(), keep_alive=True)
    try:
        streamer = SetpointStreamer(links, commands)
        takeoff = [Setpoint(k, SetpointKind.TAKEOFF, height_m=0.5, duration_s=2.0) for k in range(3)]
        other = [Setpoint(3, SetpointKind.TAKEOFF, height_m=0.5, duration_s=2.0), Setpoint(4, SetpointKind.STOP)]
        assert streamer.send(takeoff + other, keep_alive=True) == []
    finally:
        commands.close()
    assert a.commands == [encode_takeoff(0.5, 2.0)] and b.commands == []  # radio B's two differ: unicast
    assert [link.calls for link in links[:3]] == [[("takeoff", 0.5, 2.0, True)]] * 3  # they watch it, repeat if needed
    assert links[3].calls == [("takeoff", 0.5, 2.0, False)] and links[4].calls == [("stop", False)]
    assert commands.members == {0, 1, 2, 3, 4}  # fed by the radios' keep-alive: no link sends its own


def test_the_commands_key_is_validated(tmp_path):
    import tomllib

    from cfswarm.deploy.config import default_dry_run_config_path

    text = default_dry_run_config_path().read_text()

    def parse_with(table: str):
        return parse_config(tomllib.loads(text + table), base_dir=default_dry_run_config_path().parent)

    good = parse_with('\n[radio.commands]\nmode = "broadcast"\ninterval_ms = 2\n')
    assert (good.radio.commands.mode, good.radio.commands.repeats, good.radio.commands.interval_ms) == (
        "broadcast",
        15,
        2.0,
    )
    with pytest.raises(ConfigError) as error:
        parse_with('\n[radio.commands]\nmode = "multicast"\nrepeats = 0\nrepeat = 3\n')
    message = str(error.value)
    assert "radio.commands.mode" in message and "radio.commands.repeats" in message and "did you mean" in message


def test_after_a_broadcast_the_link_repeats_unicast_only_once_the_broadcast_had_its_chance():
    from cfswarm.deploy.radio.base import Telemetry
    from cfswarm.deploy.radio.cflib_manoeuvre import BROADCAST_QUIET_S, ManoeuvreRepeater, Repeated, land_confirmed

    sent: list[int] = []
    landing = Telemetry(t_ns=0, connected=True, velocity=(0.0, 0.0, 0.0), supervisor=1 << 4)
    state = {"telemetry": landing}

    def send() -> None:  # the unicast repeat gets through
        sent.append(time.monotonic_ns())
        state["telemetry"] = Telemetry(time.monotonic_ns(), True, velocity=(0.0, 0.0, -0.3), supervisor=1 << 4 | 1 << 8)

    repeater = ManoeuvreRepeater("cf1", lambda: state["telemetry"])
    started = time.monotonic_ns()
    repeater.start(Repeated("land", send, land_confirmed, period_s=0.02, window_s=5.0), broadcast=True)
    deadline = time.monotonic() + 3.0
    while not (reports := repeater.take_reports()) and time.monotonic() < deadline:
        time.sleep(0.01)
    [report] = reports
    assert len(sent) == 1 and sent[0] - started >= BROADCAST_QUIET_S * 1e9  # nothing unicast before the quiet time
    assert (report.sends, report.confirmed) == (2, True)  # the broadcast, then one unicast repeat
    assert repeater.sends == 1  # only the link's own sends


def test_the_load_estimate_counts_one_repeated_keep_alive_per_radio_when_it_is_broadcast():
    import dataclasses

    from cfswarm.deploy.config import CommandsConfig, VehicleConfig, default_dry_run_config_path, load_config
    from cfswarm.deploy.radio.crazyradio import KEEP_ALIVE_HZ, PING_HZ, expected_load

    cfg = load_config(default_dry_run_config_path())
    vehicles = tuple(VehicleConfig(f"cf{k}", f"{RADIO}/E7E7E7E7{k:02X}", f"cf{k}") for k in range(1, 18))
    armed = dataclasses.replace(cfg, vehicles=vehicles, safety=dataclasses.replace(cfg.safety, estop_watchdog=True))
    [unicast] = expected_load(armed)
    broadcast_cfg = dataclasses.replace(
        armed, radio=dataclasses.replace(armed.radio, commands=CommandsConfig(mode="broadcast", repeats=15))
    )
    [broadcast] = expected_load(broadcast_cfg)
    assert unicast.other_per_s == 17 * (KEEP_ALIVE_HZ + PING_HZ)
    assert broadcast.other_per_s == 17 * PING_HZ + 15 * KEEP_ALIVE_HZ


def test_a_radio_that_cannot_broadcast_commands_names_the_dongle_and_the_fix():
    import dataclasses

    from cfswarm.deploy.config import CommandsConfig, VehicleConfig, default_dry_run_config_path, load_config
    from cfswarm.deploy.radio.broadcast import open_radio_commands

    cfg = load_config(default_dry_run_config_path())
    vehicles = tuple(VehicleConfig(f"cf{k}", f"{RADIO}/E7E7E7E7{k:02X}", f"cf{k}") for k in range(1, 3))
    cfg = dataclasses.replace(
        cfg, vehicles=vehicles, radio=dataclasses.replace(cfg.radio, commands=CommandsConfig(mode="broadcast"))
    )
    with pytest.raises(LinkError, match=r"radio://0/80/2M.*Crazyradio 0.*\[radio.commands\] mode = \"unicast\""):
        open_radio_commands(cfg, [object(), object()])  # no Crazyradio on this machine
    unicast = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, commands=CommandsConfig()))
    assert open_radio_commands(unicast, [object(), object()]) is None


def test_on_a_crazyradio_a_burst_sets_the_retry_count_once_not_per_repeat(monkeypatch):
    """Each set_arc is a USB control transfer (docs/radio-model.md §6): a command's repeats go out under one."""
    from cflib.crtp import radiodriver

    from cfswarm.deploy.radio.broadcast import CrazyradioBroadcaster

    calls: list[tuple] = []

    class Dongle:  # what cflib's RadioManager hands out: records what the broadcaster asks of the USB device
        def __getattr__(self, name):
            return lambda *args: calls.append((name, *args))

    monkeypatch.setattr(radiodriver.RadioManager, "open", staticmethod(lambda devid: Dongle()))
    broadcaster = CrazyradioBroadcaster(RADIO)
    calls.clear()
    broadcaster.send_command(encode_stop(), CommandRepeat(repeats=3, interval_s=0.0))
    broadcaster.close()
    arcs = [c for c in calls if c[0] == "set_arc"]
    assert arcs == [("set_arc", 0), ("set_arc", radiodriver._nr_of_arc_retries)]
    assert [c[1] for c in calls if c[0] == "send_packet"] == encode_stop() * 3


def test_check_refuses_command_broadcasts_to_a_udp_radio_without_a_broadcast_address():
    import dataclasses

    from cfswarm.deploy.config import CommandsConfig, default_dry_run_config_path, load_config
    from cfswarm.deploy.radio.crazyradio import load_report

    cfg = load_config(default_dry_run_config_path())  # udp vehicles, each its own radio, no [radio.broadcast]
    cfg = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, commands=CommandsConfig(mode="broadcast")))
    _lines, problems = load_report(cfg)
    assert len(problems) == len(cfg.vehicles) and all('[radio.commands] mode = "unicast"' in p for p in problems)
    assert load_report(cfg, virtual=True)[1] == []  # a dry-run's virtual radios have their broadcast ports
