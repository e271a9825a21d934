"""The interim demo (`cfswarm fly-demo`) flies and reports, through cflib, on ports of its own."""

from __future__ import annotations

import pytest

from cfswarm.deploy.fly_demo import DemoPlan, run_demo


@pytest.mark.slow
def test_fly_demo_flies_the_square_and_the_circle_and_lands(capsys):
    report = run_demo(DemoPlan(count=2, base_port=0, leg_s=1.2, velocity_s=1.5))
    assert report.ok, report
    for vehicle in report.vehicles:
        assert max(vehicle.corners_error_m) < 0.1
        assert abs(vehicle.max_height_m - 0.5) < 0.1
        assert vehicle.velocity_path_m > 0.25  # 0.3 m/s for 1.5 s, less the controller's lag
        assert vehicle.battery_end_v < vehicle.battery_start_v  # flying drains the battery
        assert vehicle.estimate_error_m < 0.05
    assert "landed" in capsys.readouterr().out
