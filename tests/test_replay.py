"""Replay buffer: exact contents after adds (wrap-around, straddling), sampling support and
uniformity, dtypes, jit / scan / vmap equivalence, and validation errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from roca_jax.replay import BufferState, ReplayBuffer

K, D = 2, 3


@struct.dataclass
class Step:
    obs: jax.Array  # [K, D] float32
    action: jax.Array  # () int32
    reward: jax.Array  # () float32
    next_obs: jax.Array  # [K, D] float32
    terminated: jax.Array  # () float32


def steps(values):
    """Transitions whose every field encodes its id ``v``, so a sampled row can be checked
    for coming from one stored transition: obs = v, action = v, reward = 10 v,
    next_obs = v + 0.5, terminated = v % 2."""
    v = jnp.asarray(values, jnp.float32)
    ones = jnp.ones((v.shape[0], K, D), jnp.float32)
    return Step(
        obs=v[:, None, None] * ones,
        action=v.astype(jnp.int32),
        reward=10.0 * v,
        next_obs=(v[:, None, None] + 0.5) * ones,
        terminated=v % 2,
    )


def example():
    return jax.tree.map(lambda x: x[0], steps([0]))


def assert_holds(state, slot_ids):
    """Storage slot i holds transition ``slot_ids[i]`` (``None``: still empty, all zeros)."""
    data = jax.device_get(state.data)  # numpy indexing: no per-slot device dispatch
    for slot, v in enumerate(slot_ids):
        if v is None:
            for leaf in jax.tree.leaves(data):
                np.testing.assert_array_equal(leaf[slot], 0)
        else:
            np.testing.assert_array_equal(data.action[slot], v)
            np.testing.assert_array_equal(data.obs[slot], np.full((K, D), v, np.float32))
            np.testing.assert_array_equal(data.next_obs[slot], np.full((K, D), v + 0.5))
            np.testing.assert_array_equal(data.reward[slot], 10.0 * v)
            np.testing.assert_array_equal(data.terminated[slot], v % 2)


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_init_storage_shapes_and_dtypes():
    buffer = ReplayBuffer(capacity=7, batch_size=2)
    ex = {
        "obs": jnp.zeros((K, D), jnp.float32),
        "action": jnp.int32(0),
        "cont_action": jnp.zeros((4,), jnp.float32),
        "reward": jnp.float32(0.0),
        "frames": jnp.zeros((5, 6, 3), jnp.uint8),
    }
    state = buffer.init(ex)
    assert isinstance(state, BufferState)
    shapes = {k: (v.shape, v.dtype) for k, v in state.data.items()}
    assert shapes == {
        "obs": ((7, K, D), jnp.float32),
        "action": ((7,), jnp.int32),
        "cont_action": ((7, 4), jnp.float32),
        "reward": ((7,), jnp.float32),
        "frames": ((7, 5, 6, 3), jnp.uint8),
    }
    assert state.insert_position.dtype == jnp.int32 and int(state.insert_position) == 0
    assert state.size.dtype == jnp.int32 and int(state.size) == 0
    assert not bool(buffer.can_sample(state))


def test_add_then_read_back():
    buffer = ReplayBuffer(capacity=6, batch_size=2)
    state = buffer.add(buffer.init(example()), steps([7, 8, 9]))
    assert_holds(state, [7, 8, 9, None, None, None])
    assert int(state.insert_position) == 3 and int(state.size) == 3
    state = buffer.add(state, steps([1]))
    assert_holds(state, [7, 8, 9, 1, None, None])
    assert int(state.insert_position) == 4 and int(state.size) == 4


def test_wrap_around():
    buffer = ReplayBuffer(capacity=5, batch_size=2)
    state = buffer.add(buffer.init(example()), steps([0, 1, 2]))
    state = buffer.add(state, steps([3, 4, 5]))
    # 5 went to slot 0, overwriting the oldest item.
    assert_holds(state, [5, 1, 2, 3, 4])
    assert int(state.insert_position) == 1 and int(state.size) == 5


def test_batch_straddling_the_end():
    buffer = ReplayBuffer(capacity=5, batch_size=2)
    state = buffer.add(buffer.init(example()), steps([0, 1, 2, 3]))
    state = buffer.add(state, steps([4, 5, 6]))  # slots 4, 0, 1
    assert_holds(state, [5, 6, 2, 3, 4])
    assert int(state.insert_position) == 2 and int(state.size) == 5


def test_size_saturates_and_position_cycles():
    buffer = ReplayBuffer(capacity=4, batch_size=1)
    state = buffer.init(example())
    sizes, positions = [], []
    for i in range(5):
        state = buffer.add(state, steps([3 * i, 3 * i + 1, 3 * i + 2]))
        sizes.append(int(state.size))
        positions.append(int(state.insert_position))
    assert sizes == [3, 4, 4, 4, 4]
    assert positions == [3, 2, 1, 0, 3]
    # 15 items written in total into 4 slots: slot s holds the last item with id % 4 == s.
    assert_holds(state, [12, 13, 14, 11])


def test_batch_of_exactly_capacity_replaces_everything():
    buffer = ReplayBuffer(capacity=3, batch_size=1)
    state = buffer.add(buffer.init(example()), steps([0]))
    state = buffer.add(state, steps([1, 2, 3]))  # slots 1, 2, 0
    assert_holds(state, [3, 1, 2])
    assert int(state.insert_position) == 1 and int(state.size) == 3


def test_sample_returns_only_filled_items_uniformly():
    # Only 5 of 64 slots are filled; the 59 empty (all-zero) slots must never be drawn.
    # Item ids start at 1 so that a draw of an empty slot (action 0) would show up.
    # (can_sample is False here; sample itself is defined for any size >= 1.)
    buffer = ReplayBuffer(capacity=64, batch_size=50)
    filled = 5
    state = buffer.add(buffer.init(example()), steps(np.arange(1, filled + 1)))
    keys = jax.random.split(jax.random.key(0), 100)
    batch = jax.jit(jax.vmap(buffer.sample, in_axes=(None, 0)))(state, keys)
    assert batch.obs.shape == (100, 50, K, D) and batch.action.shape == (100, 50)

    ids = np.asarray(batch.action).ravel()
    assert set(ids.tolist()) <= set(range(1, filled + 1))
    # Whole transitions travel together: every field of a row encodes the same id.
    v = np.asarray(batch.action, np.float32)
    np.testing.assert_array_equal(batch.obs, np.broadcast_to(v[..., None, None], batch.obs.shape))
    np.testing.assert_array_equal(batch.next_obs, batch.obs + 0.5)
    np.testing.assert_array_equal(batch.reward, 10.0 * v)
    np.testing.assert_array_equal(batch.terminated, v % 2)

    counts = np.bincount(ids - 1, minlength=filled)
    assert counts.min() > 0
    # 5000 draws, 1000 expected per item, binomial std ~28: a +-15% band is >5 sigma.
    expected = ids.size / filled
    assert np.all(np.abs(counts - expected) < 0.15 * expected), counts


def test_sample_after_wrap_covers_whole_storage():
    buffer = ReplayBuffer(capacity=5, batch_size=4)
    state = buffer.add(buffer.init(example()), steps([0, 1, 2, 3]))
    state = buffer.add(state, steps([4, 5, 6]))  # storage [5, 6, 2, 3, 4]
    assert bool(buffer.can_sample(state))
    keys = jax.random.split(jax.random.key(1), 200)
    batch = jax.vmap(buffer.sample, in_axes=(None, 0))(state, keys)
    assert set(np.asarray(batch.action).ravel().tolist()) == {2, 3, 4, 5, 6}


def test_sample_is_pure_and_key_dependent():
    buffer = ReplayBuffer(capacity=32, batch_size=8)
    state = buffer.add(buffer.init(example()), steps(np.arange(20)))
    a = buffer.sample(state, jax.random.key(3))
    b = buffer.sample(state, jax.random.key(3))
    c = buffer.sample(state, jax.random.key(4))
    assert isinstance(a, Step)
    assert_trees_equal(a, b)
    assert not np.array_equal(a.action, c.action)


def test_can_sample():
    buffer = ReplayBuffer(capacity=10, batch_size=4)
    state = buffer.add(buffer.init(example()), steps([0, 1, 2]))
    ready = buffer.can_sample(state)
    assert ready.dtype == jnp.bool_ and ready.shape == () and not bool(ready)
    assert bool(buffer.can_sample(buffer.add(state, steps([3]))))


def test_uint8_frames_and_dtypes_preserved():
    buffer = ReplayBuffer(capacity=4, batch_size=3)
    ex = {
        "frames": jnp.zeros((2, 2, 3), jnp.uint8),
        "action": jnp.zeros((2,), jnp.float32),
        "done": jnp.bool_(False),
    }
    frames = jnp.asarray([[[[255, 0, 7]] * 2] * 2, [[[1, 128, 254]] * 2] * 2], jnp.uint8)
    batch = {
        "frames": frames,
        "action": jnp.asarray([[0.25, -1.0], [0.5, 2.0]], jnp.float32),
        "done": jnp.asarray([True, False]),
    }
    state = buffer.add(buffer.init(ex), batch)
    assert state.data["frames"].dtype == jnp.uint8
    assert state.data["done"].dtype == jnp.bool_
    np.testing.assert_array_equal(state.data["frames"][:2], frames)
    sample = buffer.sample(state, jax.random.key(0))
    assert {k: v.dtype for k, v in sample.items()} == {
        "frames": jnp.uint8,
        "action": jnp.float32,
        "done": jnp.bool_,
    }
    assert sample["frames"].shape == (3, 2, 2, 3)
    # Each sampled frame is one of the two stored ones, bit for bit.
    for f in np.asarray(sample["frames"]):
        assert any(np.array_equal(f, g) for g in np.asarray(frames))


def test_integer_batch_into_float_storage_is_cast():
    # Numpy int64 / float64 batches (e.g. from a host-side env) narrow to the stored dtype.
    buffer = ReplayBuffer(capacity=3, batch_size=1)
    state = buffer.init({"r": jnp.float32(0.0), "a": jnp.int32(0)})
    state = buffer.add(state, {"r": np.array([1, 2]), "a": np.array([3, 4], np.int64)})
    assert state.data["r"].dtype == jnp.float32 and state.data["a"].dtype == jnp.int32
    np.testing.assert_array_equal(state.data["r"], [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(state.data["a"], [3, 4, 0])


def test_jit_matches_eager():
    buffer = ReplayBuffer(capacity=5, batch_size=4)
    key = jax.random.key(2)

    def run(first, second, key):
        state = buffer.add(buffer.init(example()), first)
        state = buffer.add(state, second)
        return state, buffer.sample(state, key)

    eager = run(steps([0, 1, 2, 3]), steps([4, 5, 6]), key)
    jitted = jax.jit(run)(steps([0, 1, 2, 3]), steps([4, 5, 6]), key)
    assert_trees_equal(eager, jitted)


def test_scan_of_adds_matches_sequential_adds():
    # The trainer carries the state through lax.scan, adding one env batch per step.
    buffer = ReplayBuffer(capacity=5, batch_size=2)
    per_step = [steps([2 * t, 2 * t + 1]) for t in range(4)]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *per_step)

    @jax.jit
    def scanned(state, stacked):
        def body(state, batch):
            state = buffer.add(state, batch)
            return state, state.size

        return jax.lax.scan(body, state, stacked)

    state, sizes = scanned(buffer.init(example()), stacked)
    np.testing.assert_array_equal(sizes, [2, 4, 5, 5])
    seq = buffer.init(example())
    for batch in per_step:
        seq = buffer.add(seq, batch)
    assert_trees_equal(state, seq)
    assert_holds(state, [5, 6, 7, 3, 4])
    assert int(state.insert_position) == 3


def test_vmap_over_seeds_matches_separate_runs():
    buffer = ReplayBuffer(capacity=5, batch_size=4)
    num_seeds = 3
    # Seed s gets ids offset by 100 s, so the buffers hold disjoint data.
    firsts = [steps(100 * s + np.arange(4)) for s in range(num_seeds)]
    seconds = [steps(100 * s + np.arange(4, 7)) for s in range(num_seeds)]
    keys = jax.random.split(jax.random.key(5), num_seeds)

    def run(first, second, key):
        state = buffer.add(buffer.init(example()), first)
        state = buffer.add(state, second)
        return state, buffer.sample(state, key), buffer.can_sample(state)

    stack = lambda trees: jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
    v_state, v_batch, v_ready = jax.jit(jax.vmap(run))(stack(firsts), stack(seconds), keys)
    assert v_state.data.obs.shape == (num_seeds, 5, K, D)
    assert v_state.insert_position.shape == (num_seeds,)
    assert v_batch.action.shape == (num_seeds, 4)
    np.testing.assert_array_equal(v_ready, [True] * num_seeds)

    for s in range(num_seeds):
        state, batch, _ = run(firsts[s], seconds[s], keys[s])
        assert_trees_equal(jax.tree.map(lambda x, s=s: x[s], v_state), state)
        assert_trees_equal(jax.tree.map(lambda x, s=s: x[s], v_batch), batch)
        assert set(np.asarray(batch.action).tolist()) <= {100 * s + i for i in (2, 3, 4, 5, 6)}


def test_vmapped_states_can_be_built_then_used():
    # A seed axis added outside any single run: init broadcast over seeds, then vmapped add.
    buffer = ReplayBuffer(capacity=4, batch_size=2)
    states = jax.vmap(lambda _: buffer.init(example()))(jnp.arange(3))
    assert states.data.obs.shape == (3, 4, K, D) and states.size.shape == (3,)
    batches = jax.tree.map(lambda *xs: jnp.stack(xs), *[steps([s, s + 10]) for s in range(3)])
    states = jax.vmap(buffer.add)(states, batches)
    np.testing.assert_array_equal(states.data.action[:, :2], [[0, 10], [1, 11], [2, 12]])
    np.testing.assert_array_equal(jax.vmap(buffer.can_sample)(states), [True] * 3)


def test_buffer_is_hashable_static_config():
    a = ReplayBuffer(capacity=8, batch_size=2)
    assert a == ReplayBuffer(capacity=np.int64(8), batch_size=2)
    assert hash(a) == hash(ReplayBuffer(capacity=np.int64(8), batch_size=2))
    assert type(a.capacity) is int
    with pytest.raises(AttributeError):
        a.capacity = 9

    # Usable as a static jit argument.
    f = jax.jit(lambda buf, state: buf.can_sample(state), static_argnums=0)
    assert not bool(f(a, a.init(example())))


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "8", None])
def test_invalid_capacity(bad):
    with pytest.raises(ValueError, match=f"capacity.*{bad!r}"):
        ReplayBuffer(capacity=bad, batch_size=1)


@pytest.mark.parametrize("bad", [0, -1, 1.0, False, "2"])
def test_invalid_batch_size(bad):
    with pytest.raises(ValueError, match=f"batch_size.*{bad!r}"):
        ReplayBuffer(capacity=4, batch_size=bad)


def test_batch_size_above_capacity():
    with pytest.raises(ValueError, match=r"batch_size \(5\).*capacity \(4\)"):
        ReplayBuffer(capacity=4, batch_size=5)


def test_add_batch_larger_than_capacity_fails_at_trace_time():
    buffer = ReplayBuffer(capacity=3, batch_size=1)
    state = buffer.init(example())
    with pytest.raises(ValueError, match="4 transitions exceeds capacity 3"):
        buffer.add(state, steps([0, 1, 2, 3]))
    with pytest.raises(ValueError, match="4 transitions exceeds capacity 3"):
        jax.jit(buffer.add)(state, steps([0, 1, 2, 3]))


def test_add_rejects_mismatched_batches():
    buffer = ReplayBuffer(capacity=4, batch_size=1)
    state = buffer.init({"x": jnp.zeros((2,), jnp.float32), "f": jnp.zeros((2,), jnp.uint8)})
    ok_f = jnp.zeros((1, 2), jnp.uint8)
    with pytest.raises(ValueError, match="does not fit storage"):
        buffer.add(state, {"x": jnp.zeros((1, 3)), "f": ok_f})  # wrong trailing shape
    with pytest.raises(ValueError, match="does not fit storage"):
        buffer.add(state, {"x": jnp.zeros((2,)), "f": jnp.zeros((2,), jnp.uint8)})  # no n axis
    with pytest.raises(ValueError, match="disagree"):
        buffer.add(state, {"x": jnp.zeros((2, 2)), "f": ok_f})
    with pytest.raises(ValueError, match="structure"):
        buffer.add(state, {"x": jnp.zeros((1, 2))})
    with pytest.raises(ValueError, match="float32 values in uint8"):
        buffer.add(state, {"x": jnp.zeros((1, 2)), "f": jnp.zeros((1, 2), jnp.float32)})
