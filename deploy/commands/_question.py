"""A yes/no question to the operator on the terminal, which a stop signal ends whenever it arrives.

Not input(): its read() of stdin ends for a signal only if the signal interrupts that very system call on the main
thread, and a signal just before the read or on another thread left the command waiting for a line the operator
never types (docs/flight-operations.md §3.1). Here the wait is a select() on stdin and on the signal module's
wakeup fd, to which the C-level handler writes for every signal on any thread: the select returns and the handler
runs.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
from collections.abc import Iterator


def ask_yes_no(question: str) -> bool:
    """Prints `question` and reads a line from the terminal on stdin: True for y or yes (any case); anything else,
    the end of input (Ctrl-D) or a terminal that is gone is a no. Main thread only (the wakeup fd is)."""
    print(question, end="", flush=True)
    stdin = sys.stdin.fileno()
    line = b""
    with signal_wakeup() as woken:
        while not line.endswith(b"\n"):
            ready, _, _ = select.select([stdin, woken], [], [])
            if woken in ready:  # the handler has run as the select returned (a stop signal raised); drain, ask on
                os.read(woken, 512)
                continue
            try:
                chunk = os.read(stdin, 1024)
            except OSError:  # EIO: the terminal hung up
                return False
            if not chunk:
                return False
            line += chunk
    return line.decode(errors="replace").strip().lower() in ("y", "yes")


@contextlib.contextmanager
def signal_wakeup() -> Iterator[int]:
    """The read end of a pipe that the signal module writes a byte to for each signal caught; the previous
    wakeup fd (an asyncio loop's, say) is restored on exit. A signal caught before it is installed has set its
    handler's flag only: the handler runs at the next bytecode, before the first select."""
    woken, wake = os.pipe()
    os.set_blocking(wake, False)  # the C handler must never block
    try:
        previous = signal.set_wakeup_fd(wake, warn_on_full_buffer=False)
        try:
            yield woken
        finally:
            signal.set_wakeup_fd(previous)
    finally:
        os.close(woken)
        os.close(wake)
