"""The Pallas word-writing renderer (``envs.shapes2d_pallas``), in interpret mode on the CPU:
byte for byte equal to ``env.render`` on reset states, states after random steps (objects
removed) and arbitrary states (overlapping objects, random shapes, colours, active flags)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.shapes2d import BLANK, COLORS
from envs.shapes2d_pallas import render_batch_pallas, row_bitsets

N = 37  # not a multiple of any block: the last program's lanes are clamped


def _batch(env, params, seed=0):
    """``N`` states: reset ones, ones after random steps, and arbitrary ones."""
    n, w = env.num_objects, env.width
    k_reset, k_act, k_any = jax.random.split(jax.random.key(seed), 3)
    m = N // 3
    reset = jax.vmap(lambda k: env.reset_state(k, params))(jax.random.split(k_reset, N))

    def step(st, k):
        a = jax.random.randint(k, (N,), 0, env.num_actions)
        st = jax.vmap(lambda s, a: env.step_state(k, s, a, params)[0])(st, a)
        return st, None

    stepped, _ = jax.lax.scan(step, reset, jax.random.split(k_act, 60))
    rng = np.random.default_rng(seed)
    arbitrary = reset.replace(
        positions=jnp.asarray(rng.integers(0, w, (N, n, 2)), jnp.int32),
        active=jnp.asarray(rng.random((N, n)) < 0.8),
        shapes=jnp.asarray(rng.integers(0, BLANK, (N, n)), jnp.int32),
        colors=jnp.asarray(COLORS[rng.integers(0, 8, (N, n))]),
    )
    parts = [reset, stepped, arbitrary]
    sizes = [m, m, N - 2 * m]
    return jax.tree.map(
        lambda *xs: jnp.concatenate([x[:s] for x, s in zip(xs, sizes, strict=True)]), *parts
    )


@pytest.mark.parametrize("task,mode", [
    ("Navigation5x5", "words"), ("Navigation10x10", "words"),
    ("Navigation5x5MultiShape", "words"), ("Navigation3x3", "words"),
    ("Navigation5x5", "groups"), ("Navigation10x10", "groups"),
])
def test_pallas_render_equals_env_render(task, mode):
    env, params = envs.make(task)
    states = _batch(env, params)
    if task != "Navigation3x3":
        assert not bool(states.active.all())  # some objects were removed
    expected = np.asarray(jax.vmap(lambda s: env.render(s, params))(states))
    got = render_batch_pallas(env, states, params, interpret=True, mode=mode, block=256)
    assert got.dtype == jnp.uint8 and got.shape == expected.shape
    np.testing.assert_array_equal(np.asarray(got), expected)


def test_pallas_render_multicolor_default_block():
    env, params = envs.make("Navigation5x5MultiColor")
    states = _batch(env, params, seed=1)
    expected = np.asarray(jax.vmap(lambda s: env.render(s, params))(states))
    got = render_batch_pallas(env, states, params, interpret=True)
    np.testing.assert_array_equal(np.asarray(got), expected)


def test_row_bitsets_agree_with_object_id_mask():
    """Bit x of rows[i, y] is set iff object i covers pixel (y, x) (before painting order)."""
    env, params = envs.make("Navigation10x10")
    state = jax.tree.map(lambda x: x[N - 1], _batch(env, params, seed=2))
    rows = np.asarray(row_bitsets(env, state))  # (n, H, nw)
    size = env.image_size
    x = np.arange(size)
    covered = (rows[:, :, x // 32] >> (x % 32).astype(np.uint32)) & 1  # (n, H, W)
    top = np.zeros((size, size), np.int32)
    for i in range(env.num_objects):
        top = np.where(covered[i] != 0, i + 1, top)
    np.testing.assert_array_equal(top, np.asarray(env.object_id_mask(state, params)))


def test_vmapped_render_dispatches_the_whole_batch_to_the_kernel(monkeypatch):
    """Where the kernel is used (CUDA GPUs; forced here, in interpret mode), ``jax.vmap`` of
    ``env.render``, nested (seeds x environments) inside a jitted scan of ``env.step``, hands
    the whole flattened batch to one kernel call and gives XLA's bytes."""
    import envs.shapes2d as shapes2d
    import envs.shapes2d_pallas as shapes2d_pallas

    env, params = envs.make("Navigation5x5", max_steps=3)
    keys = jax.random.split(jax.random.key(4), 6).reshape(2, 3)

    def rollout(keys):
        def step(carry, k):
            st = carry
            k_act, k_step = jax.random.split(k)
            a = jax.random.randint(k_act, (), 0, env.num_actions)
            obs, st, *_ = env.step(k_step, st, a, params)
            return st, obs

        _, st = env.reset_env(keys, params)
        return jax.lax.scan(step, st, jax.random.split(keys, 4))[1]

    expected = np.asarray(jax.jit(jax.vmap(jax.vmap(rollout)))(keys))
    real = shapes2d_pallas.render_batch_pallas
    monkeypatch.setattr(shapes2d, "_use_pallas", lambda env_, n: True)
    monkeypatch.setattr(shapes2d_pallas, "render_batch_pallas",
                        lambda *a, **kw: real(*a, **{**kw, "interpret": True}))
    env, params = envs.make("Navigation5x5", max_steps=3)  # a fresh env: a fresh trace
    batched = jax.vmap(jax.vmap(rollout))
    got = np.asarray(jax.jit(batched)(keys))
    np.testing.assert_array_equal(got, expected)
    assert got.shape == (2, 3, 4, 50, 50, 3)
    # The traced program: kernels writing all 6 environments' 6 x 1875 words at once (the
    # reset and each step's observation), none for a single environment or a row of 3.
    assert set(_pallas_output_sizes(jax.make_jaxpr(batched)(keys).jaxpr)) == {6 * 1875}


def _pallas_output_sizes(jaxpr):
    """Output sizes of every ``pallas_call`` in ``jaxpr`` and the jaxprs nested in it."""
    sizes = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            sizes += [v.aval.size for v in eqn.outvars]
        for param in eqn.params.values():
            for sub in param if isinstance(param, (list, tuple)) else [param]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    sizes += _pallas_output_sizes(inner)
    return sizes
