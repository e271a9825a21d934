"""The virtual Crazyflie: a software Crazyflie that speaks real CRTP over UDP to unmodified cflib.

One module per CRTP port, as in cflib's own layout (link, platform, log, param, mem, commander,
high_level, localization, supervisor), plus the vehicle behind them (physics, estimator), link and
vehicle faults, one Crazyflie (crazyflie) and the many-in-one-process server (swarm).
"""

from cfswarm.deploy.virtual.crazyflie import VirtualCrazyflie
from cfswarm.deploy.virtual.faults import FaultConfig
from cfswarm.deploy.virtual.swarm import VirtualSwarm

__all__ = ["FaultConfig", "VirtualCrazyflie", "VirtualSwarm"]
