"""A shared-memory board of true rigid-body poses, written by a simulator, read by an emulator.

The virtual swarm (deploy/virtual) writes the true simulated pose of every Crazyflie here; the NatNet
emulator, which must run in a separate process (libmotioncapture's `connect` holds the GIL), reads
them. A seqlock keeps a reader from ever seeing a half-written frame without blocking the writer.

Layout of the block: u64 sequence, u32 body count, u32 pad, then per body a 32-byte UTF-8 name,
7 float64 (x, y, z, qx, qy, qz, qw) and one float64 used as the tracked flag.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from multiprocessing import resource_tracker, shared_memory

import numpy as np

from cfswarm.mocap.frame import BodyPose

_HEADER = 16
_NAME = 32
_VALUES = 8
_RECORD = _NAME + 8 * _VALUES


def _block_size(count: int) -> int:
    return _HEADER + count * _RECORD


@dataclass
class TruthBoard:
    """Owner or reader of one truth block; create() on the simulator side, attach() elsewhere."""

    shm: shared_memory.SharedMemory
    names: tuple[str, ...]
    owner: bool
    # Several simulators of one dry-run (Crazyflies, MAVLink vehicles) may write their own bodies
    # from their own threads; the seqlock needs one writer at a time.
    _write_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @classmethod
    def create(cls, names: list[str], block_name: str | None = None) -> "TruthBoard":
        for name in names:
            if len(name.encode()) > _NAME:
                raise ValueError(f"body name {name!r} is longer than {_NAME} bytes; choose a shorter name")
        shm = shared_memory.SharedMemory(name=block_name, create=True, size=_block_size(len(names)))
        buf = shm.buf
        buf[:_block_size(len(names))] = bytes(_block_size(len(names)))
        np.frombuffer(buf, dtype=np.uint32, count=1, offset=8)[0] = len(names)
        for i, name in enumerate(names):
            start = _HEADER + i * _RECORD
            buf[start:start + _NAME] = name.encode().ljust(_NAME, b"\0")
            values = cls._values_view(buf, i)
            values[:] = (0, 0, 0, 0, 0, 0, 1, 0)
        return cls(shm, tuple(names), owner=True)

    @classmethod
    def attach(cls, block_name: str) -> "TruthBoard":
        shm = shared_memory.SharedMemory(name=block_name, create=False)
        # Before Python 3.13 an attaching process registers the block with its resource tracker,
        # which unlinks it when that process exits, under the owner's feet.
        resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001
        count = int(np.frombuffer(shm.buf, dtype=np.uint32, count=1, offset=8)[0])
        names = []
        for i in range(count):
            start = _HEADER + i * _RECORD
            names.append(bytes(shm.buf[start:start + _NAME]).rstrip(b"\0").decode())
        return cls(shm, tuple(names), owner=False)

    @property
    def block_name(self) -> str:
        return self.shm.name

    @staticmethod
    def _values_view(buf, index: int) -> np.ndarray:
        return np.frombuffer(buf, dtype=np.float64, count=_VALUES, offset=_HEADER + index * _RECORD + _NAME)

    def _sequence(self) -> np.ndarray:
        return np.frombuffer(self.shm.buf, dtype=np.uint64, count=1, offset=0)

    def write(self, poses: dict[str, BodyPose]) -> None:
        """Publish the poses of the named bodies; bodies not given keep their last pose."""
        with self._write_lock:
            seq = self._sequence()
            seq[0] += 1  # odd: write in progress
            for i, name in enumerate(self.names):
                pose = poses.get(name)
                if pose is not None:
                    self._values_view(self.shm.buf, i)[:] = (*pose.position, *pose.quaternion, float(pose.tracked))
            seq[0] += 1

    def read(self, timeout_s: float = 0.1) -> dict[str, BodyPose]:
        """A consistent snapshot of every body; retries while the writer is mid-update."""
        seq = self._sequence()
        deadline = time.monotonic() + timeout_s
        while True:
            before = int(seq[0])
            if before % 2 == 0:
                rows = [self._values_view(self.shm.buf, i).copy() for i in range(len(self.names))]
                if int(seq[0]) == before:
                    return {
                        name: BodyPose(tuple(row[0:3]), tuple(row[3:7]), bool(row[7] > 0.5))
                        for name, row in zip(self.names, rows)
                    }
            if time.monotonic() > deadline:
                raise TimeoutError("truth board stayed mid-write; is the simulator writing it in a tight loop?")

    def close(self) -> None:
        self.shm.close()
        if self.owner:
            self.shm.unlink()
