"""The GP-state message one node sends its neighbours each consensus round, and its wire form.

Wire form (little-endian): magic b"CFGP", version u16, dim E u16, sender u32, sample_count u64,
t_ns i64, then E(E+1)/2 float64 (upper triangle of the sums matrix, row-major, diagonal included)
and E float64 (the sums vector). About 6.9 KB for E = 40: the matrix is symmetric, so its upper triangle is
all of it (820 of 1,600 numbers); fewer bytes would mean rounding, and replays are bit for bit
(docs/distribution.md §7). A receiver reads the sums as views of the payload and rebuilds the matrix by a gather.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PROTOCOL_VERSION = 1
_MAGIC = b"CFGP"
_HEADER = struct.Struct("<4sHHIQq")
_FLOAT = np.dtype("<f8")

#: why a message was refused; nodes count rejections under these names
REJECT_REASONS = (
    "malformed",  # not a GP-state message (magic, length, type)
    "version",  # a protocol version this node does not speak
    "shape",  # sums of another basis dimension than the node's
    "non_finite",  # NaN or inf in the sums
    "not_psd",  # a sums matrix that no set of samples can produce (not positive semi-definite)
    "stale",  # older than the round it was offered for
    "unknown_sender",  # not on the node's team roster
    "own_sender",  # claims to come from the receiving node itself
    "duplicate_sender",  # the same sender twice in one round
    "not_neighbour",  # a sender the round's weights do not link to this node
)


class MessageError(ValueError):
    """A GP-state message was refused; `reason` is one of REJECT_REASONS."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"GP-state message refused ({reason}): {detail}")
        self.reason = reason


def upper_size(dim: int) -> int:
    return dim * (dim + 1) // 2


@functools.lru_cache(maxsize=8)
def _triangle_indices(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """For an (E, E) matrix flattened row-major: where each upper-triangle entry sits (E(E+1)/2,), and which
    upper-triangle entry each cell holds (E*E,). Built once per dimension; both directions are then gathers
    (`take`), several times faster than the scatter into both triangles that every received state needed."""
    rows, cols = np.triu_indices(dim)
    upper_cells = rows * dim + cols
    entry_of_cell = np.empty(dim * dim, dtype=np.intp)
    entry_of_cell[upper_cells] = np.arange(len(rows))
    entry_of_cell[cols * dim + rows] = np.arange(len(rows))
    upper_cells.flags.writeable = False
    entry_of_cell.flags.writeable = False
    return upper_cells, entry_of_cell


@dataclass(frozen=True, eq=False)
class GPStateMessage:
    """sender's un-normalised GP state: sums_upper (E(E+1)/2,), vector (E,), the number of its own
    samples fused so far, and the sender's time t_ns when the state was taken.

    A message is immutable, its arrays included (decode and from_state make them read-only): its full
    matrix and its validation are computed once, however many nodes receive it.
    """

    sender: int
    sample_count: int
    sums_upper: np.ndarray
    vector: np.ndarray
    t_ns: int
    version: int = PROTOCOL_VERSION

    @classmethod
    def from_state(
        cls, sender: int, sample_count: int, matrix: np.ndarray, vector: np.ndarray, t_ns: int
    ) -> "GPStateMessage":
        upper_cells, _ = _triangle_indices(matrix.shape[-1])
        upper = np.asarray(matrix, dtype=np.float64).reshape(-1).take(upper_cells)
        upper.flags.writeable = False
        return cls(int(sender), int(sample_count), upper, _read_only(vector), int(t_ns))

    @property
    def dim(self) -> int:
        return int(np.size(self.vector))

    def matrix(self) -> np.ndarray:
        """The symmetric (E, E) sums matrix (read-only: built once, for validate and merge alike)."""
        return self._full_matrix

    @functools.cached_property
    def _full_matrix(self) -> np.ndarray:
        dim = self.dim
        out = np.asarray(self.sums_upper, dtype=np.float64).take(_triangle_indices(dim)[1]).reshape(dim, dim)
        out.flags.writeable = False
        return out

    def validate(self, dim: int) -> None:
        """Raise MessageError unless this is a version-1 state of basis dimension `dim` with finite,
        positive semi-definite sums."""
        verdict = validate_all([self], dim)[0]
        if verdict is not None:
            raise verdict

    @functools.cached_property
    def verdicts(self) -> dict[int, MessageError | None]:
        """Validation's outcome by basis dimension (None: valid), filled by validate_all: a message is immutable,
        so it is checked once, however many nodes receive it."""
        return {}

    def check_structure(self, dim: int) -> None:
        """The cheap checks: integer header, version, shapes, finite values, sample count."""
        if not all(isinstance(v, (int, np.integer)) for v in (self.sender, self.sample_count, self.t_ns, self.version)):
            raise MessageError("malformed", "sender, sample_count, t_ns and version must be integers")
        if self.version != PROTOCOL_VERSION:
            raise MessageError(
                "version", f"sender {self.sender} speaks version {self.version}, this node {PROTOCOL_VERSION}"
            )
        try:
            upper = np.asarray(self.sums_upper, dtype=np.float64)
            vector = np.asarray(self.vector, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise MessageError("malformed", f"sender {self.sender} sent sums that are not numbers ({error})") from None
        if upper.shape != (upper_size(dim),) or vector.shape != (dim,):
            raise MessageError(
                "shape",
                f"sender {self.sender} sent sums of shape {upper.shape} and {vector.shape}, "
                f"expected ({upper_size(dim)},) and ({dim},) for E = {dim}",
            )
        if not (np.isfinite(upper).all() and np.isfinite(vector).all()):
            raise MessageError("non_finite", f"sender {self.sender} sent NaN or inf")
        if self.sample_count < 0:
            raise MessageError("malformed", f"sender {self.sender} sent a negative sample count")

    def not_psd_error(self) -> MessageError:
        """The refusal of a sums matrix that failed the PSD test (its smallest eigenvalue, for the message)."""
        smallest = float(np.linalg.eigvalsh(self.matrix())[0])  # only on the rare failure
        return MessageError("not_psd", f"sender {self.sender} sent a sums matrix with eigenvalue {smallest:.3g}")

    def encode(self) -> bytes:
        dim = self.dim
        header = _HEADER.pack(_MAGIC, self.version, dim, self.sender, self.sample_count, self.t_ns)
        body = np.concatenate([np.asarray(self.sums_upper, dtype=_FLOAT), np.asarray(self.vector, dtype=_FLOAT)])
        return header + body.tobytes()

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> "GPStateMessage":
        """Parse the wire form; raises MessageError (malformed, version) on anything else.

        The arrays are read-only views of the payload (bytes are immutable), not copies: a receiver decodes
        every neighbour's state of every round."""
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise MessageError("malformed", f"expected bytes, got {type(payload).__name__}")
        if not isinstance(payload, bytes):
            payload = bytes(payload)  # a mutable buffer is copied once, so the views cannot change under a node
        if len(payload) < _HEADER.size:
            raise MessageError("malformed", f"{len(payload)} bytes is shorter than the {_HEADER.size}-byte header")
        magic, version, dim, sender, sample_count, t_ns = _HEADER.unpack_from(payload)
        if magic != _MAGIC:
            raise MessageError("malformed", f"bad magic {magic!r}, expected {_MAGIC!r}")
        if version != PROTOCOL_VERSION:
            raise MessageError("version", f"sender {sender} speaks version {version}, this node {PROTOCOL_VERSION}")
        expected = _HEADER.size + (upper_size(dim) + dim) * _FLOAT.itemsize
        if len(payload) != expected:
            raise MessageError("malformed", f"{len(payload)} bytes, expected {expected} for E = {dim}")
        body = np.frombuffer(payload, dtype=_FLOAT, offset=_HEADER.size)  # read-only: a view of bytes
        return cls(sender, sample_count, body[: upper_size(dim)], body[upper_size(dim) :], t_ns, version)


def validate_all(messages: Sequence[GPStateMessage], dim: int) -> list[MessageError | None]:
    """GPStateMessage.validate of each of `messages` for basis dimension `dim`: None (valid) or its refusal.

    Each verdict is cached in its message. The messages not yet checked are checked together: structure one by
    one (cheap), then one batched Cholesky of their sums matrices for the PSD test (the same per-matrix LAPACK
    factorisation, without numpy's per-call overhead, which made the PSD test ~60 us of a receiver's ~80 us per
    neighbour and round). Only when the batch fails is each matrix factorised alone, to name the culprit.

    PSD test: sums of Phi Phi^T, mixed with non-negative weights, are PSD; anything else would break the
    Cholesky factor of every node it reached. The test factorises the matrix shifted by 1e-9 times its largest
    diagonal entry (a lower bound of its largest eigenvalue, so the tolerance is never looser than 1e-9 of the
    sums' own size): four times cheaper than the eigenvalues.
    """
    structured = []
    for message in messages:
        if dim not in message.verdicts:
            try:
                message.check_structure(dim)
                structured.append(message)
            except MessageError as error:
                message.verdicts[dim] = error
    if structured:
        shifted = np.stack([m.matrix() for m in structured])
        diagonals = shifted.reshape(len(structured), dim * dim)[:, :: dim + 1]  # a view: shifted in place
        diagonals += (1e-9 * np.maximum(1.0, diagonals.max(axis=1)))[:, None]
        try:
            np.linalg.cholesky(shifted)
            passed = [True] * len(structured)
        except np.linalg.LinAlgError:
            passed = [_factorises(matrix) for matrix in shifted]
        for message, ok in zip(structured, passed):
            message.verdicts[dim] = None if ok else message.not_psd_error()
    return [message.verdicts[dim] for message in messages]


def _factorises(matrix: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        return False
    return True


def _read_only(values: np.ndarray) -> np.ndarray:
    """A read-only copy (a message's arrays never change, so what is derived from them can be cached)."""
    out = np.array(values, dtype=np.float64)
    out.flags.writeable = False
    return out
