"""Operations that one Crazyflie finishes in cflib's own threads, waited on together.

cflib is callback-driven: a connection, a log block start or a parameter write completes when a reply
arrives on the link's receive thread. Starting the operation on every vehicle first and only then
waiting on each lets a whole swarm progress in parallel without a thread per vehicle. Over UDP cflib
never resends and never times out (a lost reply waits for ever), so every wait here has a deadline.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from cfswarm.deploy.radio.base import LinkError


@dataclass
class Pending:
    """One vehicle's operation in flight; `finish()` or `fail()` is called from a cflib thread."""

    vehicle: str
    what: str
    on_timeout: str | Callable[[], str]  # what to check when no answer came (a callable is asked at timeout)
    _done: threading.Event = field(default_factory=threading.Event, repr=False)
    _error: str | None = None

    def finish(self) -> None:
        self._done.set()

    def fail(self, reason: str) -> None:
        if not self._done.is_set():
            self._error = reason
            self._done.set()

    @property
    def is_done(self) -> bool:
        return self._done.is_set()

    def wait(self, deadline: float) -> None:
        """Blocks until finished or until `deadline` (time.monotonic()); raises LinkError naming the vehicle."""
        if not self._done.wait(max(0.0, deadline - time.monotonic())):
            advice = self.on_timeout() if callable(self.on_timeout) else self.on_timeout
            raise LinkError(f"{self.vehicle}: {self.what} timed out. {advice}")
        if self._error is not None:
            raise LinkError(f"{self.vehicle}: {self.what} failed: {self._error}")


def finished(vehicle: str, what: str) -> Pending:
    """An operation that had nothing to wait for."""
    pending = Pending(vehicle, what, "")
    pending.finish()
    return pending


def wait_all(pendings: Iterable[Pending], deadline: float) -> None:
    """Waits on every operation against one shared deadline; raises one LinkError listing every failure."""
    errors = []
    for pending in pendings:
        try:
            pending.wait(deadline)
        except LinkError as error:
            errors.append(str(error))
    if errors:
        raise LinkError("\n".join(errors))
