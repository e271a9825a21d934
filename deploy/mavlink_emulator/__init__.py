"""Emulated PX4 vehicles on loopback UDP, for tests, the dry-run and `cfswarm mavlink-emulator`.

vehicle.py  the airframe (point mass with lag) and its drifting estimator
protocol.py PX4's MAVLink behaviour: commands, modes, offboard rules, failsafes, telemetry
faults.py   latency, jitter, loss and outage of each vehicle's datagram link
server.py   sockets, signing and the one thread that runs every vehicle
"""

from cfswarm.deploy.mavlink_emulator.faults import FaultConfig
from cfswarm.deploy.mavlink_emulator.protocol import AutopilotParams
from cfswarm.deploy.mavlink_emulator.server import EmulatedVehicle, MavlinkEmulator
from cfswarm.deploy.mavlink_emulator.vehicle import AirframeParams

__all__ = ["AirframeParams", "AutopilotParams", "EmulatedVehicle", "FaultConfig", "MavlinkEmulator"]
