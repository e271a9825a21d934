"""What every mocap source offers the ground station, and the checks of what a mocap reports.

A source never blocks its caller: `poll()` returns at once, `wait(timeout_s)` at the latest after
`timeout_s`. Trouble (no frames, no connection, a body missing or reported twice) arrives as
`MocapEvent`s from `events()`; preflight calls `wait_ready()`, which raises `MocapError` instead.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from cfswarm.mocap.frame import MocapFrame


class MocapError(RuntimeError):
    """A mocap could not be used; the message names what is wrong and how to fix it."""


class EventKind(enum.Enum):
    CONNECTED = "connected"
    CONNECT_TIMEOUT = "connect_timeout"
    CONNECT_FAILED = "connect_failed"
    CLIENT_DIED = "client_died"
    NO_FRAMES = "no_frames"
    FRAMES_RESUMED = "frames_resumed"
    BODY_MISSING = "body_missing"
    BODY_UNEXPECTED = "body_unexpected"
    BODY_DUPLICATED = "body_duplicated"
    NAMES_LOST = "names_lost"
    LOG_DAMAGED = "log_damaged"
    LOG_ENDED = "log_ended"


@dataclass(frozen=True)
class MocapEvent:
    """Something the loop and the log should know; `t_ns` is time.monotonic_ns() when it was noticed."""

    t_ns: int
    kind: EventKind
    message: str
    body: str | None = None


class MocapSource(Protocol):
    def start(self) -> None:
        """Begin connecting in the background; returns at once."""

    def poll(self) -> MocapFrame | None:
        """The newest frame not yet returned, or None; never blocks."""

    def wait(self, timeout_s: float) -> MocapFrame | None:
        """Like poll(), but waits up to `timeout_s` for a frame to arrive."""

    def events(self) -> list[MocapEvent]:
        """Events since the last call, oldest first."""

    def wait_ready(self, timeout_s: float) -> None:
        """Block until connected and every configured body was seen; raise MocapError otherwise."""

    def close(self) -> None: ...


# Two names whose positions agree this closely in one frame are one body defined twice.
DUPLICATE_DISTANCE_M = 1e-4


@dataclass
class BodyCheck:
    """Compares what a mocap reports with the bodies the configuration expects.

    Findings are reported once each: a configured body not seen within `grace_s` of the first frame,
    a body nobody configured, and two names that report the very same position (one rigid body
    defined twice in the mocap software, e.g. a copy left behind after a rename).
    """

    expected: tuple[str, ...]
    grace_s: float = 1.0
    _first_frame_ns: int | None = None
    _known: set[str] = field(default_factory=set)  # every name reported so far, tracked or not
    _unseen: set[str] = field(default_factory=set)  # configured bodies not yet reported tracked
    _reported: set[tuple[str, ...]] = field(default_factory=set)

    def __post_init__(self) -> None:
        duplicates = sorted({name for name in self.expected if self.expected.count(name) > 1})
        if duplicates:
            raise MocapError(
                f"bodies {duplicates} are configured for more than one agent; give each agent its own body"
            )
        self.reset()

    def reset(self) -> None:
        """Forget what was seen (after a reconnect the mocap may report a new model)."""
        self._first_frame_ns = None
        self._known = set()
        self._unseen = set(self.expected)

    @property
    def missing(self) -> list[str]:
        return [name for name in self.expected if name in self._unseen]

    def check(self, frame: MocapFrame) -> list[MocapEvent]:
        """Runs at every frame, so the steady state (nothing new, nothing missing) costs two set operations."""
        events: list[MocapEvent] = []
        if self._first_frame_ns is None:
            self._first_frame_ns = frame.t_ns
        new_names = frame.bodies.keys() - self._known
        if new_names:
            self._known |= new_names
            for name in sorted(new_names):
                if self.expected and name not in self.expected:
                    events += self._once(
                        frame.t_ns,
                        EventKind.BODY_UNEXPECTED,
                        (name,),
                        f"mocap reports body {name!r}, which no agent is configured for",
                        name,
                    )
        if self._unseen:
            self._unseen -= {name for name in self._unseen if name in frame.bodies and frame.bodies[name].tracked}
            if self._unseen and frame.t_ns - self._first_frame_ns > self.grace_s * 1e9:
                tracked = sorted(n for n, p in frame.bodies.items() if p.tracked)
                for name in self.missing:
                    events += self._once(
                        frame.t_ns,
                        EventKind.BODY_MISSING,
                        (name,),
                        f"configured body {name!r} was never reported in {self.grace_s:g} s of "
                        f"frames (tracked: {tracked}); check its name in the mocap software",
                        name,
                    )
        if frame.frame_number % 10 == 0:
            events += self._duplicates(frame)
        return events

    def _duplicates(self, frame: MocapFrame) -> list[MocapEvent]:
        tracked = [(name, pose.position) for name, pose in frame.bodies.items() if pose.tracked]
        if len(tracked) < 2:
            return []
        names = [name for name, _ in tracked]
        positions = np.array([position for _, position in tracked])
        distances = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
        events = []
        for i, j in zip(*np.nonzero(np.triu(distances < DUPLICATE_DISTANCE_M, k=1))):
            pair = tuple(sorted((names[i], names[j])))
            events += self._once(
                frame.t_ns,
                EventKind.BODY_DUPLICATED,
                pair,
                f"bodies {pair[0]!r} and {pair[1]!r} report the same pose: one rigid body under two "
                f"names; delete one of them in the mocap software",
                pair[0],
            )
        return events

    def _once(self, t_ns: int, kind: EventKind, key: tuple[str, ...], message: str, body: str) -> list[MocapEvent]:
        if (kind.value, *key) in self._reported:
            return []
        self._reported.add((kind.value, *key))
        return [MocapEvent(t_ns, kind, message, body)]
