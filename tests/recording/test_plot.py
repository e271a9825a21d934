"""`cfswarm plot` writes its PNGs from a flight log written by the Recorder."""

import matplotlib.image
import numpy as np
import pytest

from cfswarm.deploy.cli import main
from cfswarm.deploy.recording import topics
from cfswarm.deploy.recording.plot import assigned_target_distances, load_flight, plot_flight
from cfswarm.deploy.recording.reader import FlightLog
from cfswarm.deploy.recording.recorder import Recorder
from cfswarm.deploy.recording.synthetic import SyntheticMission, run_info

EXPECTED = ["trajectories.png", "fig7_strip.png", "distance_to_target.png", "health.png"]


@pytest.mark.slow  # matplotlib renders four full figures: about 3 s alone, 10 s on a loaded machine
def test_plot_command_writes_every_png(flight_log, tmp_path, capsys):
    out = tmp_path / "plots"
    assert main(["plot", str(flight_log), "--out", str(out), "--snapshots", "2"]) == 0
    printed = capsys.readouterr().out.split()
    assert [p.rsplit("/", 1)[-1] for p in printed] == EXPECTED
    for name in EXPECTED:
        image = matplotlib.image.imread(out / name)
        assert image.shape[0] > 300 and image.shape[1] > 600, name
        assert np.std(image[..., :3]) > 0.05, f"{name} is blank"


def test_flight_data_from_the_log(flight_log, mission):
    with FlightLog.open(flight_log) as log:
        data = load_flight(log)
    assert data.agents == mission.agent_names()
    assert len(data.positions["cf1"].t_s) == mission.ticks
    assert len(data.targets.values) == mission.ticks // mission.policy_every
    assert len(data.obstacles) == 2 and data.fence == ((-2.0, -2.0), (2.0, 2.0))
    assert data.gp_extent == (-2.0, 2.0, -2.0, 2.0)
    assert [e[2] for e in data.events][0] == "takeoff"
    times, distances = assigned_target_distances(data)
    assert len(times) == len(data.targets.t_s)
    for d in distances.values():  # 3 agents, 3 targets: everyone is assigned, inside the 4 m x 4 m arena
        assert np.all(np.isfinite(d)) and np.all((d >= 0) & (d < 4 * np.sqrt(2)))


def test_log_without_maps_or_scene_still_plots(tmp_path):
    path = tmp_path / "bare.mcap"
    with Recorder(path, run_info(SyntheticMission())) as recorder:
        for tick in range(20):
            t = tick * 10_000_000
            recorder.write(topics.TF, t, topics.transforms_message(t, {"cf1": ((0.1 * tick, 0.0, 1.0), (0, 0, 0, 1))}))
    written = plot_flight(path, tmp_path / "out")
    assert [p.name for p in written] == ["trajectories.png", "health.png"]


def test_plot_errors_are_clear(flight_log, tmp_path, capsys):
    assert main(["plot", str(flight_log), "--out", str(tmp_path), "--agent", "cf9"]) == 2
    assert "no GP maps for agent 'cf9'" in capsys.readouterr().err
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(flight_log.read_bytes()[:5000])
    assert main(["plot", str(broken)]) == 2
    assert "cfswarm recover" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plot"])
