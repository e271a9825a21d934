"""What each of cfswarm's worker processes does first (the mocap client's and the NatNet emulator's in mocap/,
a radio's in deploy/radio/): die with the process that started it, and leave the stop signals to it.

It sits in the root package and imports nothing of cfswarm, below every package that starts a worker
(README's import arrows), so that none of them borrows it from another.
"""

from __future__ import annotations

import ctypes
import os
import signal

PR_SET_PDEATHSIG = 1  # prctl(2): the signal this process gets when its parent dies


def die_with_parent(parent_pid: int) -> None:
    """Asks Linux to kill this worker when its parent dies: it may be stuck in C code with no way out. Exits at
    once if the parent is already gone (it died before the request was made)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
    except OSError:
        pass
    if os.getppid() != parent_pid:
        os._exit(0)


def ignore_stop_signals() -> None:
    """A Ctrl-C, a closed terminal or a service manager signals the whole process group, and the flight still
    needs its workers (the mocap, the radios) while it lands; the parent stops each worker itself."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)
