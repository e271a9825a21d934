"""Motion capture: sources (libmotioncapture, recorded logs), the tracker and its health figures,
and the NatNet emulator that serves a virtual swarm's true poses to the real mocap client."""
