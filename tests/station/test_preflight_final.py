"""Which preflight refusals end the preflight at once (waiting cannot clear them) and which get its timeout
(docs/lab-path.md §10), on made-up inputs."""

import dataclasses

import pytest

from cfswarm.deploy.config import load_config
from cfswarm.deploy.radio.cflib_identity import VehicleIdentity
from cfswarm.deploy.station.phases import preflight_checks
from tests.station.test_lab_config import CONFIGS
from tests.station.test_preflight_identity import POSITIONS, StillLink, track

NAMES = ("cf1", "cf2", "cf3")


def report_with(cfg=None, readings=None, tracks=None, identities=None):
    """The preflight of three still Crazyflies, cf2's telemetry changed by `readings` (field -> value)."""
    cfg = cfg or load_config(CONFIGS / "lab_a3t3o2.toml")
    links = [StillLink(n, POSITIONS[n]) for n in NAMES]
    links[1].reading = dataclasses.replace(links[1].reading, **(readings or {}))
    tracks = tracks if tracks is not None else {n: track(n) for n in NAMES}
    return preflight_checks(cfg, links, tracks, 2, identities=identities)


@pytest.mark.parametrize(
    ("readings", "failed"),
    [
        ({"locked": True}, {"not locked"}),
        ({"battery_v": 3.2}, {"battery"}),
        ({"supervisor": 1 << 7}, {"not crashed"}),  # CRASHED
    ],
)
def test_a_lock_a_low_battery_or_a_crash_is_final(readings, failed):
    report = report_with(readings=readings)
    assert {c.name for c in report.failures()} == failed and {c.vehicle for c in report.failures()} == {"cf2"}
    assert report.settled


def test_a_missing_deck_an_old_firmware_and_an_unread_identity_are_final():
    cfg = load_config(CONFIGS / "lab_a3t3o2.toml")
    new = dataclasses.replace(cfg.vehicles[0], min_protocol_version=12)
    deck = dataclasses.replace(cfg.vehicles[1], required_decks=("bcLighthouse4",))
    cfg = dataclasses.replace(cfg, vehicles=(new, deck, cfg.vehicles[2]))
    fine = VehicleIdentity(12, "02a18fc2", (), {})
    for identities in (
        {"cf1": fine, "cf2": fine, "cf3": fine},  # cf2 lacks its deck
        {"cf1": dataclasses.replace(fine, protocol_version=11), "cf3": fine},  # cf1 needs 12
        {"cf3": "cf3: the Crazyflie did not report its CRTP protocol version; update its firmware"},
    ):
        report = report_with(cfg, identities=identities)
        assert not report.passed and report.settled, report.failures()


def test_a_body_turned_from_its_heading_and_one_outside_the_fence_are_final():
    turned = report_with(tracks={"cf1": track("cf1"), "cf2": track("cf2", 40.0), "cf3": track("cf3")})
    assert [(c.vehicle, c.name) for c in turned.failures()] == [("cf2", "yaw")] and turned.settled
    cfg = load_config(CONFIGS / "lab_a3t3o2.toml")
    fence = dataclasses.replace(cfg.safety, geofence_min_m=(-0.5, -0.5, 0.0))  # cf2 stands at x = 1.0
    fence = dataclasses.replace(fence, geofence_max_m=(0.5, 1.5, 2.0))
    outside = report_with(dataclasses.replace(cfg, safety=fence))
    assert [(c.vehicle, c.name) for c in outside.failures()] == [("cf2", "inside geofence")] and outside.settled


@pytest.mark.parametrize(
    "readings",
    [
        {"connected": False},  # still connecting
        {"battery_v": None},  # no battery reading yet
        {"position": (1.3, 0.0, 0.0)},  # the estimator has not converged yet
    ],
)
def test_what_waiting_can_clear_is_not_final(readings):
    report = report_with(readings=readings)
    assert not report.passed and not report.settled, report.failures()


def test_an_untracked_body_is_not_final_even_outside_every_check_that_needs_its_position():
    report = report_with(tracks={"cf1": track("cf1"), "cf3": track("cf3")})
    assert {c.name for c in report.failures()} == {"tracked", "estimator converged", "inside geofence"}
    assert not report.settled
