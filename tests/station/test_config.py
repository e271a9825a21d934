"""Validation of the flight configuration: every problem names the key, the value and what is allowed."""

import copy
import tomllib
from pathlib import Path

import pytest

from cfswarm.deploy.config import (
    ConfigError,
    config_to_dict,
    default_dry_run_config_path,
    load_config,
    loads_config,
    parse_config,
)

CONFIGS = Path(__file__).parents[2] / "deploy" / "configs"


@pytest.fixture
def lab() -> dict:
    return tomllib.loads((CONFIGS / "lab_a3t3o2.toml").read_text())


def problems(data: dict) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(data, "test.toml")
    return info.value.problems


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = load_config(path)
    assert len(cfg.vehicles) == 3 and len(cfg.mission.targets) == 3 and len(cfg.mission.obstacles) == 2
    assert cfg.policy_steps == 100


def test_round_trip_through_plain_data_is_identical():
    cfg = load_config(default_dry_run_config_path())
    assert parse_config(copy.deepcopy(config_to_dict(cfg))) == cfg


def test_unknown_key_suggests_the_right_one(lab):
    lab["workspace"]["half_size"] = lab["workspace"].pop("half_size_m")
    found = problems(lab)
    assert "workspace.half_size: unknown key (did you mean 'half_size_m'?)" in found
    assert any(p.startswith("workspace.half_size_m missing") for p in found)


def test_unit_in_a_string_is_refused_with_the_unit(lab):
    lab["safety"]["max_speed_m_s"] = "0.5 m/s"
    [found] = problems(lab)
    assert "safety.max_speed_m_s = '0.5 m/s'" in found and "m/s" in found and "plain number" in found


def test_out_of_range_names_the_range(lab):
    lab["workspace"]["altitude_m"] = -1.0
    lab["mission"]["sigma_n"] = 0
    found = problems(lab)
    assert any(p.startswith("workspace.altitude_m = -1.0: expected a number in (0, 10] metres") for p in found)
    assert any(p.startswith("mission.sigma_n = 0.0") for p in found)


def test_missing_section_and_wrong_choice(lab):
    del lab["mocap"]
    lab["vehicles"][0]["backend"] = "ros"
    found = problems(lab)
    assert any(p.startswith("mocap missing") for p in found)
    assert "vehicles[0].backend = 'ros': expected one of crazyflie, mavlink" in found


def test_two_vehicles_on_one_rigid_body(lab):
    lab["vehicles"][2]["rigid_body"] = "cf1"
    [found] = problems(lab)
    assert found.startswith("vehicles[2].rigid_body = 'cf1': already used by vehicles[0]")


def test_target_outside_the_workspace(lab):
    lab["mission"]["targets"][1]["position_m"] = [2.5, 0.0]
    [found] = problems(lab)
    assert found.startswith("mission.targets[1].position_m = [2.5, 0.0]: outside the workspace")
    assert "x in [-2, 2]" in found


def test_geofence_must_contain_the_workspace_and_batteries_be_ordered(lab):
    lab["safety"]["geofence_max_m"] = [1.0, 2.3, 1.8]
    lab["safety"]["battery_critical_v"] = 3.6
    found = problems(lab)
    assert len(found) == 2
    assert any("must contain the workspace" in p for p in found)
    assert any(p.startswith("safety.battery_critical_v = 3.6: must be below battery_warning_v") for p in found)


def test_mavlink_vehicle_needs_a_system_id_and_an_existing_key(lab, tmp_path):
    lab["vehicles"][0].update(backend="mavlink", uri="udpin:127.0.0.1:14550", signing_key_file="nope.key")
    found = problems(lab)
    assert any(p.startswith("vehicles[0].mavlink_system_id missing") for p in found)
    assert any(p.startswith("vehicles[0].signing_key_file = 'nope.key': expected an existing file") for p in found)
    (tmp_path / "cf1.key").write_bytes(bytes(32))
    lab["vehicles"][0].update(mavlink_system_id=7, signing_key_file="cf1.key")
    cfg = parse_config(lab, base_dir=tmp_path)
    assert cfg.vehicles[0].mavlink_system_id == 7 and cfg.vehicles[0].signing_key_file.endswith("cf1.key")


def test_optitrack_needs_an_ip_literal(lab):
    lab["mocap"] = {"type": "optitrack", "host": "localhost"}
    [found] = problems(lab)
    assert found.startswith("mocap.host = 'localhost': expected an IP address")


def test_every_problem_is_reported_at_once(lab):
    lab["vehicles"][0]["uri"] = "http://cf1"
    lab["mission"]["targets"][0]["motion"] = "circle"
    lab["logging"]["record"] = ["mocap", "video"]
    found = problems(lab)
    assert len(found) == 3, found


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        loads_config("[workspace\n")
    with pytest.raises(ConfigError, match="absent.toml: no such file"):
        load_config(tmp_path / "absent.toml")


def test_policy_is_a_baseline_or_an_existing_file_next_to_the_config(lab, tmp_path):
    lab["mission"]["policy"] = "actor.pt"
    [found] = problems(lab)
    assert found.startswith("mission.policy = 'actor.pt': expected one of classical, hover, random or an exported")
    (tmp_path / "actor.pt").write_bytes(b"")
    assert parse_config(lab, base_dir=tmp_path).mission.policy == str(tmp_path / "actor.pt")


def test_mocap_options_are_those_libmotioncapture_reads(lab):
    lab["mocap"]["options"] = {"enable_objects": True, "port": 801}
    [found] = problems(lab)
    assert found.startswith("mocap.options.port: libmotioncapture's vicon client has no such option")
    lab["mocap"]["options"] = {"enable_objects": True}
    assert parse_config(lab).mocap.options == {"enable_objects": "true"}


def test_link_recovery_and_the_e_stop_watchdog_are_config_choices_with_safe_defaults(lab):
    cfg = parse_config(copy.deepcopy(lab), "test.toml")
    assert (cfg.safety.link_recovery, cfg.safety.link_give_up_s, cfg.safety.estop_watchdog) == ("land", 5.0, False)
    lab["safety"].update(link_recovery="hover", link_give_up_s=0, estop_watchdog="yes")
    found = problems(lab)
    assert "safety.link_recovery = 'hover': expected one of land, rejoin" in found
    assert any(p.startswith("safety.link_give_up_s = 0") for p in found)
    assert any(p.startswith("safety.estop_watchdog = 'yes'") for p in found)


def test_a_landing_faster_than_the_firmware_descends_is_warned_about_with_the_duration_that_fits():
    """docs/lab-path.md §6.1: the planner's polynomial peaks at 35/16 of its mean speed, the PID descends <= 1.1 m/s."""
    import dataclasses

    from cfswarm.deploy.config import default_dry_run_config_path, landing_warnings, load_config

    cfg = load_config(default_dry_run_config_path())
    assert landing_warnings(cfg) == []  # 1 m in 2.5 s: 0.88 m/s at the peak
    fast = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, land_duration_s=1.0))
    (line,) = landing_warnings(fast)  # one line for every vehicle at that height
    assert (
        line.startswith("3 vehicles (cf1, cf2, cf3)") and "2.19 m/s descent" in line and "land_duration_s >= 2" in line
    )
