"""What an operator asks of a flight: the request (`Operator`, for every vehicle or for one), and the calls that
other threads make (the live view's server, a script), held until the loop takes them at its next tick.

The station reads it (a tick's input, deploy/station/inputs.py), the live view and the script API write it;
it lives below all three so that none of them imports another for it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from enum import Enum


class Operator(str, Enum):
    """The operator's request, for every vehicle (a stop signal, or a key) or for one (a key)."""

    NONE = "none"
    LAND_ALL = "land all"  # the first stop signal, or the key L
    STOP_ALL = "stop all"  # the second stop signal, or the key X: motors off
    LAND = "land"  # one vehicle, by the key l
    STOP = "stop"  # one vehicle's motors off, by the key x
    # The flight's own program ends it (a script's land(), docs/script-api.md §2): every vehicle lands and the
    # flight completed, where LAND_ALL is an abort.
    FINISH = "finish"

    @property
    def lands(self) -> bool:
        return self in (Operator.LAND_ALL, Operator.LAND, Operator.FINISH)

    @property
    def stops(self) -> bool:
        return self in (Operator.STOP_ALL, Operator.STOP)

    def over(self, other: "Operator") -> "Operator":
        """The stronger of two requests: a stop beats a landing, an abort's landing a finish, and any of them none."""

        def rank(request: Operator) -> tuple[bool, bool, bool]:
            return request.stops, request.lands, request is not Operator.FINISH

        return self if rank(self) >= rank(other) else other


@dataclass(frozen=True)
class OperatorCall:
    """One thing an operator's program asked of the flight, for the loop to log (and act on) at its next tick."""

    text: str  # the event's text
    source: str  # the event's source, e.g. "live-view" or "script"
    action: Operator | None = None  # a request for every vehicle; None: the call is only logged


class OperatorCalls:
    """Calls made from other threads (the live view's server, a script), held until the loop takes them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._calls: list[OperatorCall] = []

    def push(self, call: OperatorCall) -> None:
        with self._lock:
            self._calls.append(call)

    def take(self) -> list[OperatorCall]:
        """The calls since the last take, in order."""
        with self._lock:
            calls, self._calls = self._calls, []
        return calls
