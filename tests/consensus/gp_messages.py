"""GP-state messages for the consensus tests: a valid one from a node that fused a few readings, and a copy with
fields changed (the constructor is the wire form's, so a changed copy can break any rule the receiver checks)."""

from cfswarm.consensus import GPNode, GPStateMessage


def valid_message(sender, rng):
    node = GPNode(sender, range(10))
    node.fuse(rng.uniform(-1, 1, (3, 2)), rng.normal(size=3))
    return node.to_message(t_ns=5)


def changed_message(message, **changes):
    fields = dict(
        sender=message.sender,
        sample_count=message.sample_count,
        sums_upper=message.sums_upper.copy(),
        vector=message.vector.copy(),
        t_ns=message.t_ns,
        version=message.version,
    )
    fields.update(changes)
    return GPStateMessage(**fields)
