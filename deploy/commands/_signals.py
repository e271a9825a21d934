"""The stop signals of a command that serves until it is told to stop (docs/flight-operations.md §7)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

# What asks a command to end (docs/flight-operations.md §1): Ctrl-C, a service manager or `kill`, a closed terminal.
SERVER_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that any of the stop signals sets, for the command's whole life; the old handlers come back on exit.

    The handlers are installed whatever the process inherited: a script's background job (`cmd &` without job
    control) starts with SIGINT ignored, and Python then installs no KeyboardInterrupt handler, so such a server
    never ended on SIGINT (docs/flight-operations.md §7). Installed before the set-up, a signal during it only sets
    the event, and the command stops as soon as the set-up is done.
    """
    stop = threading.Event()
    previous = {signum: signal.signal(signum, lambda *_: stop.set()) for signum in SERVER_STOP_SIGNALS}
    try:
        yield stop
    finally:
        for signum, handler in previous.items():
            if handler is not None:  # None: a handler not installed from Python, which cannot be put back
                signal.signal(signum, handler)
