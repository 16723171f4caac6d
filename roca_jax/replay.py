"""A uniform replay buffer that lives on the device, for use inside ``jit`` / ``lax.scan``.

The buffer is split in two so that the training loop can stay a pure function:

- :class:`ReplayBuffer` is static configuration (``capacity``, ``batch_size``). It is frozen and
  hashable, so it can be closed over or passed as a static argument without retracing;
- :class:`BufferState` is the pytree that changes: the storage plus the write position and the
  fill level. It is what the trainer carries through ``lax.scan`` and what ``jax.vmap`` maps
  over when several seeds train side by side (every leaf then gets a leading seed axis).

A transition is any pytree (a dict, a ``flax.struct`` dataclass, ...). The storage keeps one
array per leaf, ``[capacity, *leaf.shape]`` in the leaf's own dtype, so uint8 frames cost one
byte per pixel rather than four. All shapes are static: the number of transitions per ``add``
is the leading axis of the batch (the number of parallel environments).
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

PyTree = Any

# ``insert_position + n`` is computed in int32 with ``n <= capacity``, so the sum stays below
# ``2 * capacity``; this bound keeps it from overflowing.
MAX_CAPACITY = 2**30


@struct.dataclass
class BufferState:
    """The mutable part of a replay buffer.

    ``data``: the transition pytree with every leaf ``[capacity, *leaf.shape]``;
    ``insert_position: () int32``, the slot the next transition goes to, in ``[0, capacity)``;
    ``size: () int32``, the number of filled slots, saturating at ``capacity``. The filled slots
    are always ``[0, size)`` because writing starts at slot 0 and only wraps once all are full.

    Under ``jax.vmap`` over seeds every field gains a leading seed axis ``[S, ...]``.
    """

    data: PyTree
    insert_position: jax.Array
    size: jax.Array


def _check_positive_int(name: str, value: Any) -> int:
    # bool is an Integral subclass, but ``capacity=True`` is surely a mistake, not 1.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _is_lossy_cast(src: jnp.dtype, dst: jnp.dtype) -> bool:
    """Whether storing ``src`` values in a ``dst`` slot would silently lose their meaning.

    Narrowing within a kind (float64 -> float32, int64 -> int32) is allowed, since that is what
    JAX does anyway with x64 disabled; crossing kinds downwards (float frames into uint8
    storage, which would truncate [0, 1] images to zeros) is rejected.
    """
    if jnp.issubdtype(dst, jnp.bool_):
        return not jnp.issubdtype(src, jnp.bool_)
    if jnp.issubdtype(dst, jnp.integer):
        return jnp.issubdtype(src, jnp.inexact)
    if jnp.issubdtype(dst, jnp.floating):
        return jnp.issubdtype(src, jnp.complexfloating)
    return False


@dataclasses.dataclass(frozen=True)
class ReplayBuffer:
    """Static configuration and the pure functions of a uniform replay buffer.

    ``capacity``: number of transitions kept (the oldest are overwritten first);
    ``batch_size``: number of transitions :meth:`sample` returns.

    Example::

        buffer = ReplayBuffer(capacity=100_000, batch_size=256)
        state = buffer.init(one_transition)             # leaves [capacity, ...]
        state = buffer.add(state, transitions)          # leaves [num_envs, ...]
        batch = buffer.sample(state, key)               # leaves [batch_size, ...]
        ready = buffer.can_sample(state)                # () bool
    """

    capacity: int
    batch_size: int

    def __post_init__(self):
        # Validate in plain Python, before any tracing, so a bad config fails at construction
        # with a readable message instead of deep inside a jitted training step.
        capacity = _check_positive_int("capacity", self.capacity)
        batch_size = _check_positive_int("batch_size", self.batch_size)
        if capacity > MAX_CAPACITY:
            raise ValueError(f"capacity must be at most {MAX_CAPACITY}, got {capacity}")
        if batch_size > capacity:
            # size saturates at capacity, so can_sample would never become true.
            raise ValueError(f"batch_size ({batch_size}) must not exceed capacity ({capacity})")
        # Normalise numpy integers to int so equal configs hash equally.
        object.__setattr__(self, "capacity", capacity)
        object.__setattr__(self, "batch_size", batch_size)

    def init(self, example: PyTree) -> BufferState:
        """An empty buffer whose storage matches ``example``, a pytree of ONE transition.

        Only the shapes and dtypes of ``example`` are used. Storage leaves are
        ``[capacity, *leaf.shape]`` zeros in the leaf's dtype.
        """

        def empty(leaf):
            leaf = jnp.asarray(leaf)
            return jnp.zeros((self.capacity, *leaf.shape), leaf.dtype)

        return BufferState(
            data=jax.tree.map(empty, example),
            insert_position=jnp.zeros((), jnp.int32),
            size=jnp.zeros((), jnp.int32),
        )

    def add(self, state: BufferState, batch: PyTree) -> BufferState:
        """Write the ``n`` transitions of ``batch`` (leaves ``[n, *leaf.shape]``) at the write
        position, wrapping around the end of the storage and overwriting the oldest entries.

        ``n`` is static and must be at most ``capacity`` (ValueError at trace time otherwise),
        which also makes the ``n`` target slots distinct.
        """
        data_leaves, data_def = jax.tree.flatten(state.data)
        batch_leaves, batch_def = jax.tree.flatten(batch)
        if batch_def != data_def:
            raise ValueError(f"batch structure {batch_def} does not match the buffer's {data_def}")
        batch_leaves = [jnp.asarray(leaf) for leaf in batch_leaves]
        n = self._batch_length(data_leaves, batch_leaves)

        # Modular indices handle a batch that straddles the end of the storage with a single
        # scatter, instead of splitting it into two dynamic slices.
        idx = (state.insert_position + jnp.arange(n, dtype=jnp.int32)) % self.capacity
        new_leaves = [
            store.at[idx].set(leaf.astype(store.dtype), unique_indices=True)
            for store, leaf in zip(data_leaves, batch_leaves, strict=True)
        ]
        return BufferState(
            data=jax.tree.unflatten(data_def, new_leaves),
            insert_position=((state.insert_position + n) % self.capacity).astype(jnp.int32),
            size=jnp.minimum(state.size + n, self.capacity).astype(jnp.int32),
        )

    def _batch_length(self, data_leaves, batch_leaves) -> int:
        """The static leading length shared by every batch leaf, after checking each leaf's
        shape and dtype against its storage."""
        n = None
        for store, leaf in zip(data_leaves, batch_leaves, strict=True):
            if leaf.ndim == 0 or leaf.shape[1:] != store.shape[1:]:
                raise ValueError(
                    f"batch leaf of shape {leaf.shape} does not fit storage of shape "
                    f"{store.shape}: expected [n, *{store.shape[1:]}]"
                )
            if n is None:
                n = leaf.shape[0]
            elif leaf.shape[0] != n:
                raise ValueError(
                    f"batch leaves disagree on the number of transitions: {n} vs {leaf.shape[0]}"
                )
            if _is_lossy_cast(leaf.dtype, store.dtype):
                raise ValueError(f"cannot store {leaf.dtype} values in {store.dtype} storage")
        if n is None:
            raise ValueError("batch has no array leaves")
        if n > self.capacity:
            # More than capacity would write some slots twice in one scatter, with an
            # unspecified winner; refuse rather than keep an arbitrary subset.
            raise ValueError(f"batch of {n} transitions exceeds capacity {self.capacity}")
        return n

    def sample(self, state: BufferState, key: jax.Array) -> PyTree:
        """``batch_size`` transitions drawn uniformly with replacement from the filled slots
        ``[0, size)``; leaves ``[batch_size, *leaf.shape]``, same structure as stored.

        Only meaningful when :meth:`can_sample` holds; on an empty buffer it returns copies of
        slot 0 (zeros) rather than failing, since a jitted step cannot raise.
        """
        # maxval >= 1 keeps randint well defined on an empty buffer.
        idx = jax.random.randint(
            key, (self.batch_size,), 0, jnp.maximum(state.size, 1), dtype=jnp.int32
        )
        return jax.tree.map(lambda store: store[idx], state.data)

    def can_sample(self, state: BufferState) -> jax.Array:
        """``() bool``: whether the buffer holds at least ``batch_size`` transitions."""
        return state.size >= self.batch_size
