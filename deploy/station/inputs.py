"""What one tick of the loop reads from the outside world, and nothing else.

A tick is a pure function of its TickInput and the station's state: the mocap frame (if one
arrived), what each vehicle last reported (its VehicleStatus, deploy/radio/base.py), and the operator's
request. The flight log records all of
it, so a replay feeds the same inputs and gets the same outputs. The tick's clock is `t_ns`: the
frame's receipt time when a frame arrived, else the time the loop stopped waiting for one.
"""

from __future__ import annotations

from dataclasses import dataclass

from cfswarm.deploy.operator import Operator as Operator  # re-exported: part of a TickInput
from cfswarm.deploy.radio.base import Telemetry
from cfswarm.deploy.radio.base import VehicleStatus as VehicleStatus  # re-exported: part of a TickInput
from cfswarm.mocap.frame import MocapFrame


@dataclass(frozen=True)
class TickInput:
    t_ns: int
    frame: MocapFrame | None
    vehicles: tuple[VehicleStatus, ...]  # per vehicle, in the configuration's order
    operator: Operator = Operator.NONE
    # The full telemetry, for the log and the live view only: the pipeline reads `vehicles`.
    telemetry: tuple[Telemetry, ...] = ()
    # Per vehicle, the operator's request for that one alone (the live view's keys); empty: none.
    requests: tuple[Operator, ...] = ()

    def operator_for(self, i: int) -> Operator:
        """What the operator asks of vehicle i: the request for all or the one for it, whichever is stronger."""
        return self.operator.over(self.requests[i]) if self.requests else self.operator
