"""A started cflib log block whose samples go to a callback, with its start confirmation as a Pending."""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig

from cfswarm.deploy.radio.base import LinkError
from cfswarm.deploy.radio.cflib_pending import Pending

# (Crazyflie's 24-bit millisecond timestamp, {"group.name": value})
SampleCallback = Callable[[int, Mapping[str, float]], None]


@dataclass
class LogStats:
    """What one block delivered: samples in all, and those since its last (re)start with the
    Crazyflie-side time span they cover."""

    samples: int = 0
    restarts: int = 0
    span_samples: int = 0
    first_cf_ms: int | None = None
    last_cf_ms: int | None = None
    max_gap_s: float = 0.0  # longest wait between two samples on the host since the last (re)start
    last_host_s: float | None = None  # time.monotonic() of the last sample

    def rate_hz(self) -> float | None:
        """Samples per second of Crazyflie time since the last (re)start (the 24-bit ms clock wraps after 4.6 h)."""
        if self.span_samples < 2 or self.first_cf_ms is None or self.last_cf_ms is None:
            return None
        span_ms = (self.last_cf_ms - self.first_cf_ms) % (1 << 24)
        return (self.span_samples - 1) * 1000.0 / span_ms if span_ms else None


class LogStream:
    """One log block on one Crazyflie; create with `start()`, wait on `.started`."""

    def __init__(self, vehicle: str, name: str, variables: Sequence[str], period_ms: int, on_sample: SampleCallback):
        self.vehicle = vehicle
        self.name = name
        self.variables = tuple(variables)
        self.period_ms = period_ms
        self._on_sample = on_sample
        self._lock = threading.Lock()
        self._stats = LogStats()
        self._new_config()

    def _new_config(self) -> None:
        self._config = LogConfig(name=self.name, period_in_ms=self.period_ms)
        for variable in self.variables:
            self._config.add_variable(variable)  # fetched as the TOC's own type
        self.started = Pending(
            self.vehicle,
            f"starting log block {self.name!r}",
            "The Crazyflie did not confirm the block: check the link, or that the block fits the firmware's "
            "limits (16 blocks, 128 variables, 26 bytes each).",
        )
        self._config.data_received_cb.add_callback(self._received)
        self._config.started_cb.add_callback(self._started)
        self._config.error_cb.add_callback(self._error)

    def restart(self, cf: Crazyflie) -> None:
        """Creates the block again, for a Crazyflie that dropped it (rebooted, or 1 s without hearing us).

        The old block is deleted first: the Crazyflie answers ENOENT, which cflib accepts, and that frees
        the slot cflib counts against the firmware's 16-block limit.
        """
        self.stop()
        self._new_config()
        with self._lock:
            self._stats.restarts += 1
            self._stats.span_samples = 0
            self._stats.first_cf_ms = self._stats.last_cf_ms = None
            self._stats.max_gap_s, self._stats.last_host_s = 0.0, None
        self.start(cf)

    def start(self, cf: Crazyflie) -> "LogStream":
        """Adds and starts the block; raises LinkError at once if a variable is not in the log TOC."""
        try:
            cf.log.add_config(self._config)
        except KeyError as error:
            raise LinkError(
                f"{self.vehicle}: log variable {error} is not in the Crazyflie's log TOC; its firmware "
                f"is too old or built without it. Update the firmware or drop the variable."
            ) from error
        except AttributeError as error:  # cflib refuses oversized blocks and bad periods before sending
            raise LinkError(f"{self.vehicle}: log block {self.name!r} refused by cflib: {error}") from error
        self._config.start()
        return self

    def stop(self) -> None:
        """Stops and deletes the block (both fire-and-forget; a dead link just drops them)."""
        if self._config.cf is not None and self._config.cf.link is not None:
            self._config.delete()

    @property
    def stats(self) -> LogStats:
        with self._lock:
            return dataclasses.replace(self._stats)

    def _received(self, timestamp: int, data: dict, _config: LogConfig) -> None:
        now = time.monotonic()
        with self._lock:
            if self._stats.last_host_s is not None:
                self._stats.max_gap_s = max(self._stats.max_gap_s, now - self._stats.last_host_s)
            self._stats.last_host_s = now
            self._stats.samples += 1
            self._stats.span_samples += 1
            if self._stats.first_cf_ms is None:
                self._stats.first_cf_ms = timestamp
            self._stats.last_cf_ms = timestamp
        self._on_sample(timestamp, data)

    def _started(self, _config: LogConfig, started: bool) -> None:
        if started:
            self.started.finish()

    def _error(self, _config: LogConfig, message: str) -> None:
        self.started.fail(f"log block {self.name!r}: {message}")
