"""Manoeuvres that get through a lossy link: a Crazyflie's takeoff, land and stop, repeated (docs/lab-path.md §8).

A high-level command and a stop setpoint are single unacknowledged packets over UDP and in a broadcast, and a
landing after streamed setpoints needs two of them (docs/lab-path.md §7). `ManoeuvreRepeater` sends a
manoeuvre at once, from the caller, and then, from a thread of its own, again every `period_s` until what the
vehicle's telemetry shows confirms it, or its window closes; a stop, which no telemetry confirms in time, is
sent a fixed number of times. Repeats are harmless: the firmware refuses a second takeoff or land while the
first is flown. How each repeated manoeuvre went is kept as a `ManoeuvreReport` for the station's events.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Callable

from cfswarm.deploy.radio.base import ManoeuvreReport, Telemetry
from cfswarm.deploy.radio.cflib_telemetry import FLYING_BIT, HL_ACTIVE_BIT, supervisor_bit

REPEAT_PERIOD_S = 0.15  # longer than a status sample's period (10 Hz): a command that got through is seen first
# The commander watchdog stops a vehicle 2 s after its last setpoint (docs/lab-path.md §7): a landing that has
# not got through by then comes too late, and a takeoff this late is caught by the station's liftoff check.
CONFIRM_WINDOW_S = 2.0
MOVING_MPS = 0.05  # the vertical speed that shows the planner flies the manoeuvre (noise is well below it)
STOP_REPEATS = 10
STOP_PERIOD_S = 0.05
# After a broadcast first send (docs/radio-model.md §11), whose own repeats cover a lost packet, the link waits this
# long before repeating unicast: about when a landing's descent shows in the telemetry (docs/lab-path.md §8), so a
# manoeuvre that got through is confirmed first, and one that did not still has a second before the watchdog.
BROADCAST_QUIET_S = 0.5

# (telemetry now, the first send's time, the telemetry before it) -> what confirms the manoeuvre, or None
Confirmation = Callable[[Telemetry, int, Telemetry], "str | None"]


@dataclass(frozen=True)
class Repeated:
    """One manoeuvre: how to send it, and what confirms it (None: sent `repeats` times, unconfirmed)."""

    name: str
    send: Callable[[], None]
    confirm: Confirmation | None
    period_s: float = REPEAT_PERIOD_S
    window_s: float = CONFIRM_WINDOW_S
    repeats: int = 0  # for a manoeuvre without confirmation


def takeoff_confirmed(telemetry: Telemetry, since_ns: int, before: Telemetry) -> str | None:
    """In telemetry that arrived after `since_ns`: the planner, idle before (on the ground nothing else starts
    it), is active (bit 8); or it flies and the vehicle climbs."""
    idle_before = before.supervisor is not None and not supervisor_bit(before.supervisor, HL_ACTIVE_BIT)
    if (
        idle_before
        and telemetry.t_ns > since_ns
        and telemetry.supervisor is not None
        and supervisor_bit(telemetry.supervisor, HL_ACTIVE_BIT)
    ):
        return "planner active"
    return _planner_moving(telemetry, since_ns, +1.0, "climbing")


def land_confirmed(telemetry: Telemetry, since_ns: int, _before: Telemetry) -> str | None:
    """The planner flies it and the vehicle descends; or it does not fly at all (nothing to land). The planner's
    bit alone is not enough: a land whose notify-setpoint-stop was lost sets it too (docs/lab-path.md §7)."""
    if (
        telemetry.t_ns > since_ns
        and telemetry.supervisor is not None
        and not supervisor_bit(telemetry.supervisor, FLYING_BIT)
    ):
        return "it reports not flying"
    return _planner_moving(telemetry, since_ns, -1.0, "descending")


def _planner_moving(telemetry: Telemetry, since_ns: int, sign: float, verb: str) -> str | None:
    bits, velocity = telemetry.supervisor, telemetry.velocity
    if telemetry.t_ns <= since_ns or bits is None or velocity is None:
        return None
    if supervisor_bit(bits, HL_ACTIVE_BIT) and sign * velocity[2] >= MOVING_MPS:
        return f"planner active, {verb} at {abs(velocity[2]):.2f} m/s"
    return None


class ManoeuvreRepeater:
    """One vehicle's manoeuvres: one at a time (a new one ends the repeats of the one before)."""

    def __init__(self, vehicle: str, telemetry: Callable[[], Telemetry]):
        self.vehicle = vehicle
        self._telemetry = telemetry
        self._reports: collections.deque[ManoeuvreReport] = collections.deque()
        self._cancel: threading.Event | None = None
        self._lock = threading.Lock()
        self.sends = 0  # every send of every manoeuvre, the first ones included

    def start(self, manoeuvre: Repeated, broadcast: bool = False) -> None:
        """Sends it now (a LinkError from the first send reaches the caller), then repeats it in the background.
        `broadcast`: the radio's broadcast was the first send (docs/radio-model.md §11); only the repeats, when
        the telemetry does not confirm it, go from this link."""
        self.cancel()
        before = self._telemetry()
        started_ns = time.monotonic_ns()
        if not broadcast:
            manoeuvre.send()
        cancel = threading.Event()
        with self._lock:
            self.sends += 0 if broadcast else 1
            self._cancel = cancel
        quiet_until_ns = started_ns + round(BROADCAST_QUIET_S * 1e9) if broadcast else started_ns
        threading.Thread(
            target=self._repeat,
            args=(manoeuvre, started_ns, before, cancel, quiet_until_ns),
            daemon=True,
            name=f"cflib-{manoeuvre.name}-{self.vehicle}",
        ).start()

    def cancel(self) -> None:
        with self._lock:
            if self._cancel is not None:
                self._cancel.set()
                self._cancel = None

    def take_reports(self) -> list[ManoeuvreReport]:
        """The reports since the last call (thread-safe)."""
        reports = []
        while self._reports:
            reports.append(self._reports.popleft())
        return reports

    def _repeat(
        self, manoeuvre: Repeated, started_ns: int, before: Telemetry, cancel: threading.Event, quiet_until_ns: int
    ) -> None:
        sends, deadline_ns = 1, started_ns + round(manoeuvre.window_s * 1e9)
        confirmed_by = None
        while not cancel.wait(manoeuvre.period_s):
            if manoeuvre.confirm is not None:
                confirmed_by = manoeuvre.confirm(self._telemetry(), started_ns, before)
                if confirmed_by is not None or time.monotonic_ns() >= deadline_ns:
                    break
            elif sends >= manoeuvre.repeats:
                break
            if time.monotonic_ns() < quiet_until_ns:
                continue  # the broadcast's repeats are still the better bet
            try:
                manoeuvre.send()
            except Exception as error:  # noqa: BLE001 - the link went down or was closed: say so, stop repeating
                self._report(manoeuvre, sends, started_ns, False, f"a repeat failed: {error}")
                return
            sends += 1
            with self._lock:
                self.sends += 1
        if cancel.is_set() and confirmed_by is None:
            if sends > 1:  # the next manoeuvre took over before this one was confirmed
                self._report(manoeuvre, sends, started_ns, None, "superseded by the next manoeuvre")
            return
        if manoeuvre.confirm is None:
            self._report(manoeuvre, sends, started_ns, None, "repeated: nothing confirms it in time")
        elif confirmed_by is not None:
            if sends > 1:
                self._report(manoeuvre, sends, started_ns, True, confirmed_by)
        else:
            self._report(
                manoeuvre,
                sends,
                started_ns,
                False,
                f"its telemetry never confirmed it within {manoeuvre.window_s:.1f} s",
            )

    def _report(self, manoeuvre: Repeated, sends: int, started_ns: int, confirmed: bool | None, detail: str) -> None:
        self._reports.append(
            ManoeuvreReport(
                self.vehicle, manoeuvre.name, sends, confirmed, (time.monotonic_ns() - started_ns) / 1e9, detail
            )
        )
