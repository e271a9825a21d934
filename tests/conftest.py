"""Fixtures shared by the test folders."""

from __future__ import annotations

import sys
from collections.abc import Callable

import pytest


@pytest.fixture
def as_a_background_job() -> Callable[..., list[str]]:
    """The command line of `cfswarm ARGV...` started as a script's `cmd &` starts it (a shell without job control:
    make, CI): with SIGINT ignored, which exec keeps (docs/flight-operations.md §7)."""

    def command_line(*argv: str) -> list[str]:
        exec_ignoring_sigint = (
            "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); os.execv(sys.argv[1], sys.argv[1:])"
        )
        return [sys.executable, "-c", exec_ignoring_sigint, sys.executable, "-m", "cfswarm", *argv]

    return command_line
