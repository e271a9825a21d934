"""What one tick of the loop reads from the outside world, and nothing else.

A tick is a pure function of its TickInput and the station's state: the mocap frame (if one
arrived), what each vehicle last reported, and the operator's request. The flight log records all of
it, so a replay feeds the same inputs and gets the same outputs. The tick's clock is `t_ns`: the
frame's receipt time when a frame arrived, else the time the loop stopped waiting for one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

from cfswarm.deploy.radio.base import Telemetry
from cfswarm.mocap.frame import MocapFrame


class Operator(str, Enum):
    NONE = "none"
    LAND_ALL = "land all"  # the first Ctrl-C
    STOP_ALL = "stop all"  # the second Ctrl-C: motors off


@dataclass(frozen=True)
class TickInput:
    t_ns: int
    frame: MocapFrame | None
    telemetry: tuple[Telemetry, ...]  # per vehicle, in the configuration's order
    operator: Operator = Operator.NONE


def telemetry_age_s(telemetry: Telemetry, now_ns: int) -> float:
    """How long ago the vehicle last reported (inf: never)."""
    return math.inf if telemetry.t_ns == 0 else max(0, now_ns - telemetry.t_ns) / 1e9


_TUPLE_FIELDS = {"position", "velocity"}
_TELEMETRY_FIELDS = {f.name for f in fields(Telemetry)}


def telemetry_from_dict(data: dict) -> Telemetry:
    """The inverse of dataclasses.asdict for a recorded Telemetry (fields a newer writer added are ignored)."""
    values = {k: (tuple(v) if k in _TUPLE_FIELDS and v is not None else v)
              for k, v in data.items() if k in _TELEMETRY_FIELDS}
    return Telemetry(**values)
