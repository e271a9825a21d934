"""The GP-state message's receive path: zero-copy decode, the header-only sender, batched validation."""

import numpy as np
import pytest

from cfswarm.consensus import GPNode, GPStateMessage, MessageError
from cfswarm.consensus.message import validate_all
from tests.consensus.gp_messages import changed_message, valid_message


def test_decode_is_a_read_only_view_of_the_payload_and_a_mutable_buffer_is_copied(rng):
    payload = valid_message(3, rng).encode()
    decoded = GPStateMessage.decode(payload)
    assert np.shares_memory(decoded.sums_upper, np.frombuffer(payload, dtype=np.uint8))
    assert not decoded.sums_upper.flags.writeable and not decoded.vector.flags.writeable
    buffer = bytearray(payload)
    from_buffer = GPStateMessage.decode(buffer)
    buffer[-8:] = bytes(8)  # the sender's buffer changes after the decode: the message does not
    assert np.array_equal(from_buffer.vector, decoded.vector)


def test_the_full_matrix_and_the_upper_triangle_round_trip_bit_for_bit(rng):
    node = GPNode(1, range(3))
    node.fuse(rng.uniform(-1, 1, (7, 2)), rng.normal(size=7))
    message = GPStateMessage.decode(node.to_message(1).encode())
    assert np.array_equal(message.matrix(), node.sums.matrix)
    assert np.array_equal(message.matrix(), message.matrix().T)


def test_a_batch_gives_each_message_the_verdict_it_gets_alone(rng):
    good = [valid_message(s, rng) for s in (1, 2, 3)]
    upper = good[0].sums_upper.copy()
    upper[0] = -5.0  # a negative diagonal entry: not positive semi-definite
    not_psd = changed_message(good[0], sums_upper=upper)
    upper = good[1].sums_upper.copy()
    upper[5] = np.inf
    non_finite = changed_message(good[1], sums_upper=upper)
    short = changed_message(good[2], vector=np.zeros(39))
    batch = [good[0], not_psd, good[1], non_finite, short, good[2]]
    verdicts = validate_all(batch, 40)
    assert [None if v is None else v.reason for v in verdicts] == [None, "not_psd", None, "non_finite", "shape", None]
    assert "eigenvalue" in str(verdicts[1])
    # alone, fresh copies get the same verdicts; and the batch's are cached in each message
    for message, verdict in zip(batch, verdicts):
        alone = changed_message(message)
        if verdict is None:
            alone.validate(40)
        else:
            with pytest.raises(MessageError) as refused:
                alone.validate(40)
            assert refused.value.reason == verdict.reason
        assert message.verdicts[40] is verdict
