"""Field helper shared by the frozen ``flax.struct`` configs (``TrainConfig``, ``SlateConfig``,
``PPOConfig``)."""

from flax import struct


def static(default):
    """A config field that is not a pytree leaf: it fixes shapes, sizes or loop lengths, so it
    is part of the compiled program (and cannot carry a vmapped axis)."""
    return struct.field(pytree_node=False, default=default)
