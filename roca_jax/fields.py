"""Field helpers shared by the frozen ``flax.struct`` configs (``TrainConfig``, ``SlateConfig``,
``PPOConfig``)."""

import dataclasses
import numbers
import typing

import numpy as np
from flax import struct

#: What each annotated type admits, said in an error message.
_KINDS = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def static(default):
    """A config field that is not a pytree leaf: it fixes shapes, sizes or loop lengths, so it
    is part of the compiled program (and cannot carry a vmapped axis)."""
    return struct.field(pytree_node=False, default=default)


def _admits(kind, value, leaf: bool) -> bool:
    if leaf and hasattr(value, "dtype") and kind in (int, float):
        return value.dtype.kind in "iuf"  # a stacked (vmapped) numeric field
    if kind is bool:
        return isinstance(value, bool | np.bool_)
    if isinstance(value, bool | np.bool_):
        return False
    if kind is float:
        return isinstance(value, numbers.Real)  # numpy scalars too
    if kind is int:
        return isinstance(value, numbers.Integral)
    return isinstance(value, kind)


def check_types(config) -> None:
    """Raise ``ValueError`` naming the first field of ``config`` whose value is not of its
    annotated type (``int``, ``float``, ``bool`` or ``str``; an integer is a number too), e.g.
    ``gamma='abc' must be a number``: a typo in ``--set`` or in a config file is named,
    not met later as an error inside JAX. A ``Literal[...]`` field must hold one of its
    values (``conv_dtype='float16' is not one of 'float32', 'bfloat16'``). Fields of other
    annotations are checked by the config's own ``validate``."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        kind = hints.get(f.name)
        value = getattr(config, f.name)
        if typing.get_origin(kind) is typing.Literal:
            allowed = typing.get_args(kind)
            if value not in allowed:
                raise ValueError(f"{f.name}={value!r} is not one of "
                                 f"{', '.join(map(repr, allowed))}")
            continue
        if kind not in _KINDS:
            continue
        if not _admits(kind, value, f.metadata.get("pytree_node", True)):
            raise ValueError(f"{f.name}={value!r} must be {_KINDS[kind]}")
