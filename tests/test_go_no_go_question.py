"""The questions a command asks on the operator's terminal (the go/no-go, the reboot of locked Crazyflies), on a
pseudo-terminal: the answers, and that a stop signal ends the question at once however it arrives
(docs/flight-operations.md §3.1). The race is forced: the signal is delivered to another thread right after the
prompt is out, so no system call of the main thread is interrupted by it, only the handler's flag is set."""

from __future__ import annotations

import contextlib
import os
import pty
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from cfswarm.deploy.commands._flight import go_no_go
from cfswarm.deploy.commands._power import ask_to_reboot
from cfswarm.deploy.station.phases import Check, PreflightReport
from cfswarm.deploy.station.runner import STOP_SIGNALS, Interrupted, OperatorSignals

PASSED = PreflightReport((Check("cf1", "battery", True, "4.10 V"),))
QUESTIONS: dict[str, tuple[Callable[[], bool], str]] = {
    "go/no-go": (lambda: go_no_go("dry-run", False)(PASSED), "take off? [y/N]"),
    "reboot": (lambda: ask_to_reboot(["cf1"], False), "Reboot now? [y/N]"),
}
RESCUE_S = 5.0  # a question still open this long after the signal is the defect; it is then answered to end the test


@contextlib.contextmanager
def on_a_terminal(monkeypatch) -> Iterator[tuple[int, int]]:
    """sys.stdin a pseudo-terminal, sys.stdout a pipe: the terminal's master fd and the pipe's read end."""
    master, slave = pty.openpty()
    printed, stdout = os.pipe()
    with open(slave, encoding="utf-8") as stdin, open(stdout, "w", encoding="utf-8") as out:
        monkeypatch.setattr(sys, "stdin", stdin)
        monkeypatch.setattr(sys, "stdout", out)
        try:
            yield master, printed
        finally:
            os.close(master)
            os.close(printed)


def wait_for(fd: int, text: str, timeout_s: float = 10.0) -> None:
    seen = b""
    deadline = time.monotonic() + timeout_s
    while text.encode() not in seen:
        assert time.monotonic() < deadline, f"no {text!r} in {seen!r}"
        seen += os.read(fd, 4096)


@pytest.mark.parametrize("question", QUESTIONS)
@pytest.mark.parametrize("signum", STOP_SIGNALS, ids=lambda s: s.name)
def test_a_stop_signal_that_interrupts_no_read_still_ends_the_question(monkeypatch, question, signum):
    ask, prompt = QUESTIONS[question]
    rescued = threading.Event()
    finished = threading.Event()

    def signal_from_another_thread(master: int, printed: int) -> None:
        wait_for(printed, prompt)  # the main thread is between the prompt and its wait for a line
        signal.pthread_kill(threading.get_ident(), signum)  # handled on this thread: the main one reads on
        if not finished.wait(RESCUE_S):
            rescued.set()
            os.write(master, b"n\n")

    with on_a_terminal(monkeypatch) as (master, printed), OperatorSignals():
        sender = threading.Thread(target=signal_from_another_thread, args=(master, printed), daemon=True)
        sender.start()
        try:
            with pytest.raises(Interrupted) as stop:
                ask()
        finally:
            finished.set()
            sender.join()
    assert not rescued.is_set(), f"the question was still waiting for a line {RESCUE_S} s after {signum.name}"
    assert stop.value.signal is signum


@pytest.mark.parametrize("question", QUESTIONS)
@pytest.mark.parametrize(("typed", "answer"), [(b"y\n", True), (b" YES \n", True), (b"n\n", False), (b"\n", False)])
def test_only_y_or_yes_is_a_yes(monkeypatch, question, typed, answer):
    ask, prompt = QUESTIONS[question]
    with on_a_terminal(monkeypatch) as (master, printed), OperatorSignals():
        os.write(master, typed)
        assert ask() is answer
        wait_for(printed, prompt)


@pytest.mark.parametrize("question", QUESTIONS)
def test_end_of_input_is_a_no(monkeypatch, question):
    ask, _prompt = QUESTIONS[question]
    with on_a_terminal(monkeypatch) as (master, _printed), OperatorSignals():
        os.write(master, b"\x04")  # Ctrl-D on an empty line: the terminal's end of input
        assert ask() is False
