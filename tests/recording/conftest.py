from pathlib import Path

import pytest

from cfswarm.deploy.recording.synthetic import SyntheticMission, write_synthetic_flight

MISSION = SyntheticMission(agents=3, ticks=300)


@pytest.fixture(scope="session")
def mission() -> SyntheticMission:
    return MISSION


@pytest.fixture(scope="session")
def flight_log(tmp_path_factory) -> Path:
    """A closed synthetic 3-agent flight (300 mocap ticks, 30 policy steps) written through the Recorder."""
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    stats = write_synthetic_flight(path, MISSION, queue_size=100_000)
    assert stats.dropped == 0 and stats.errors == 0, stats
    return path
