"""Link faults of one emulated MAVLink vehicle, with the virtual Crazyflie's vocabulary (FaultConfig).

Latency and jitter per direction, loss per direction, and an outage (silence both ways) act on whole
UDP datagrams. Unlike the virtual Crazyflie, loss here hits every datagram, commands included: the
MAVLink command protocol re-sends a COMMAND_LONG until it is acknowledged, so a lost command is a
retry, not a hang. Battery sag and motor failure act on the airframe (server.py applies them).
"""

from __future__ import annotations

import random

from cfswarm.deploy.virtual.faults import DelayLine, FaultConfig

__all__ = ["FaultConfig", "FaultyLink"]


class FaultyLink:
    """Both directions of one vehicle's datagram link, each through its own loss and delay line."""

    def __init__(self, faults: FaultConfig, seed: int):
        self.faults = faults
        self._rng = random.Random(seed)
        self._uplink = DelayLine(random.Random(seed + 1))
        self._downlink = DelayLine(random.Random(seed + 2))
        self.dropped_up = 0
        self.dropped_down = 0

    def inbound(self, datagram: object, now: float) -> None:
        """A datagram from the ground station; it reaches the vehicle later, or never."""
        f = self.faults
        if f.outage or (f.uplink_loss and self._rng.random() < f.uplink_loss):
            self.dropped_up += 1
            return
        self._uplink.push(datagram, now, f.uplink_latency_ms, f.uplink_jitter_ms)

    def outbound(self, datagram: object, now: float) -> None:
        f = self.faults
        if f.outage or (f.downlink_loss and self._rng.random() < f.downlink_loss):
            self.dropped_down += 1
            return
        self._downlink.push(datagram, now, f.downlink_latency_ms, f.downlink_jitter_ms)

    def due_inbound(self, now: float) -> list:
        return self._uplink.pop_due(now)

    def due_outbound(self, now: float) -> list:
        return self._downlink.pop_due(now)

    def next_due(self) -> float | None:
        dues = [d for d in (self._uplink.next_due(), self._downlink.next_due()) if d is not None]
        return min(dues) if dues else None
