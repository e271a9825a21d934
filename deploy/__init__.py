"""Deployment: configuration, the ground-station loop, safety, radio backends (cflib, MAVLink),
the virtual Crazyflie, the flight recorder and replayer, and the `cfswarm` command."""
