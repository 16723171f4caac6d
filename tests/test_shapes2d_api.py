"""The functional environment API: reset distribution, auto-reset, variants, vmap, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.shapes2d import ALT_COLORS, ALT_SHAPES, COLORS

PAPER_TASKS = ["Navigation5x5", "PushingNoAgent5x5", "Navigation10x10",
               "Navigation5x5MultiShape", "Navigation5x5MultiColor"]


def batch_reset(env, params, n, seed=0):
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)


@pytest.mark.parametrize(
    "task,size,num_actions",
    [("Navigation5x5", 50, 16), ("PushingNoAgent5x5", 50, 16), ("Navigation10x10", 100, 28),
     ("Navigation5x5MultiShape", 50, 16), ("Navigation5x5MultiColor", 50, 16),
     ("Navigation3x3", 30, 4)],
)
def test_paper_task_sizes(task, size, num_actions):
    env, params = envs.make(task)
    assert env.observation_space(params).shape == (size, size, 3)
    assert env.action_space(params).n == num_actions
    assert int(params.max_steps) == 100


def test_reset_places_all_objects_on_distinct_cells_uniformly():
    env, params = envs.make("Navigation5x5")
    _, states = batch_reset(env, params, 5000)
    pos = np.asarray(states.positions)
    cells = pos[..., 0] * 5 + pos[..., 1]
    assert all(len(set(row)) == 5 for row in cells)
    assert np.asarray(states.active).all() and (np.asarray(states.step) == 0).all()
    # Each object is uniform over the 25 cells: 200 expected per cell.
    for i in range(5):
        counts = np.bincount(cells[:, i], minlength=25)
        assert counts.min() > 140 and counts.max() < 260, counts


def test_same_key_same_episode_and_different_keys_differ():
    env, params = envs.make("PushingNoAgent5x5")
    reset = jax.jit(env.reset)
    obs_a, st_a = reset(jax.random.key(7), params)
    obs_b, st_b = reset(jax.random.key(7), params)
    obs_c, st_c = reset(jax.random.key(8), params)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(st_a.positions, st_b.positions)
    assert not np.array_equal(st_a.positions, st_c.positions)

    def rollout(key):
        def body(carry, k):
            state = carry
            k_act, k_step = jax.random.split(k)
            action = env.action_space(params).sample(k_act)
            obs, state, reward, *_ = env.step(k_step, state, action, params)
            return state, (obs, reward)
        _, out = jax.lax.scan(body, st_a, jax.random.split(key, 50))
        return out

    (o1, r1), (o2, r2) = jax.jit(rollout)(jax.random.key(3)), jax.jit(rollout)(jax.random.key(3))
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)


def test_base_tasks_never_swap_shapes_or_colours():
    env, params = envs.make("Navigation5x5")
    _, states = batch_reset(env, params, 500)
    assert (np.asarray(states.shapes) == np.arange(5)).all()
    assert (np.asarray(states.colors) == COLORS[:5]).all()


def test_multishape_swaps_each_of_the_first_three_shapes_independently_with_probability_half():
    env, params = envs.make("Navigation5x5MultiShape")
    _, states = batch_reset(env, params, 4000)
    shapes = np.asarray(states.shapes)
    swapped = shapes[:, :3] == ALT_SHAPES
    assert ((shapes[:, :3] == np.arange(3)) | swapped).all()
    np.testing.assert_allclose(swapped.mean(axis=0), 0.5, atol=0.03)
    np.testing.assert_allclose((swapped[:, 0] & swapped[:, 1]).mean(), 0.25, atol=0.03)
    np.testing.assert_allclose(swapped.all(axis=1).mean(), 0.125, atol=0.02)
    assert (shapes[:, 3:] == [3, 4]).all()
    assert (np.asarray(states.colors) == COLORS[:5]).all()


def test_multicolor_swaps_each_of_the_first_three_colours_independently_with_probability_half():
    env, params = envs.make("Navigation5x5MultiColor")
    _, states = batch_reset(env, params, 4000)
    colors = np.asarray(states.colors)
    swapped = (colors[:, :3] == ALT_COLORS).all(axis=-1)
    assert ((colors[:, :3] == COLORS[:3]).all(axis=-1) | swapped).all()
    np.testing.assert_allclose(swapped.mean(axis=0), 0.5, atol=0.03)
    np.testing.assert_allclose((swapped[:, 1] & swapped[:, 2]).mean(), 0.25, atol=0.03)
    assert (colors[:, 3:] == COLORS[3:5]).all()
    assert (np.asarray(states.shapes) == np.arange(5)).all()
    # Yellow circle, brown triangle, pink square, as the paper specifies.
    assert ALT_COLORS.tolist() == [[255, 255, 51], [166, 86, 40], [247, 129, 191]]


def test_auto_reset_after_truncation_reports_the_finished_episode(make_state):
    env, params = envs.make("Navigation5x5", max_steps=2)
    state = make_state(env, [[2, 2], [0, 0], [0, 4], [4, 0], [4, 4]])
    step = jax.jit(env.step)
    _, state, r1, *_ = step(jax.random.key(1), state, 1, params)  # object 0 left
    final_expected = env.render(state.replace(positions=state.positions.at[0].set([2, 0])), params)
    obs, new_state, r2, term, trunc, info = step(jax.random.key(2), state, 1, params)
    assert bool(trunc) and not bool(term) and bool(info["done"])
    assert int(new_state.step) == 0 and float(new_state.episode_return) == 0.0
    np.testing.assert_array_equal(obs, env.render(new_state, params))
    np.testing.assert_array_equal(info["final_observation"], final_expected)
    assert np.asarray(info["final_state"].positions[0]).tolist() == [2, 0]
    assert int(info["episode_length"]) == 2
    assert float(info["episode_return"]) == pytest.approx(float(r1) + float(r2))
    assert float(info["episode_return"]) == pytest.approx(-0.02)


def test_auto_reset_after_termination(make_state):
    env, params = envs.make("Navigation5x5")
    state = make_state(env, [[2, 2], [0, 0], [0, 4], [4, 0], [2, 3]],
                       active=[True, False, False, False, True])
    obs, new_state, reward, term, trunc, info = env.step(jax.random.key(0), state, 3, params)
    assert bool(term) and bool(info["is_success"]) and bool(info["done"])
    assert np.asarray(new_state.active).all()
    assert float(info["episode_return"]) == pytest.approx(0.99)
    assert int(info["episode_length"]) == 1


def test_step_without_end_keeps_the_episode_going(make_state):
    env, params = envs.make("Navigation5x5")
    state = make_state(env, [[2, 2], [0, 0], [0, 4], [4, 0], [4, 4]])
    obs, new_state, _, _, _, info = env.step(jax.random.key(0), state, 0, params)
    assert not bool(info["done"])
    assert np.asarray(new_state.positions[0]).tolist() == [3, 2]
    np.testing.assert_array_equal(obs, info["final_observation"])


def test_vmap_over_1024_environments_matches_single_calls():
    env, params = envs.make("PushingNoAgent5x5")
    n = 1024
    obs, states = batch_reset(env, params, n)
    keys = jax.random.split(jax.random.key(5), n)
    actions = jax.random.randint(jax.random.key(6), (n,), 0, env.num_actions)
    out = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, states, actions, params)
    assert out[0].shape == (n, 50, 50, 3) and out[2].shape == (n,)
    for b in [0, 17, 1023]:
        one_state = jax.tree.map(lambda x, b=b: x[b], states)
        single = env.step(keys[b], one_state, actions[b], params)
        np.testing.assert_array_equal(out[0][b], single[0])
        assert float(out[2][b]) == pytest.approx(float(single[2]))


def test_params_can_differ_per_vmapped_environment():
    env, params = envs.make("Navigation5x5")
    batched = jax.tree.map(lambda x: jnp.stack([x, x]), params)
    batched = batched.replace(max_steps=jnp.array([1, 5]))
    _, states = batch_reset(env, params, 2)
    _, _, _, _, trunc, _ = jax.vmap(env.step_env, in_axes=(None, 0, None, 0))(
        jax.random.key(0), states, 0, batched
    )
    assert np.asarray(trunc).tolist() == [True, False]


def test_object_features(make_state):
    env, params = envs.make("Navigation5x5")
    state = make_state(env, [[2, 2], [0, 0], [0, 4], [4, 0], [4, 4]],
                       active=[True, False, True, True, True])
    f = np.asarray(env.object_features(state, params))
    assert f.shape == (5, 8)
    np.testing.assert_allclose(f[:, :2], [[0.5, 0.5], [0, 0], [0, 1], [1, 0], [1, 1]])
    assert f[:, 2].tolist() == [1, 0, 1, 1, 1]
    np.testing.assert_array_equal(f[:, 3:], np.eye(5))


def test_id_mask_and_render_agree():
    env, params = envs.make("Navigation10x10")
    _, state = env.reset(jax.random.key(4), params)
    ids = np.asarray(env.object_id_mask(state, params))
    rgb = np.asarray(env.render(state, params))
    palette = np.concatenate([[[0, 0, 0]], np.asarray(state.colors)])
    np.testing.assert_array_equal(rgb, palette[ids])
    assert set(np.unique(ids)) == set(range(9))


def test_unknown_task_lists_the_known_names():
    with pytest.raises(ValueError, match="unknown task 'Navigation7x7'.*Navigation5x5.*"
                                         "PushingNoAgent5x5.*Navigation10x10"):
        envs.make("Navigation7x7")


def test_unknown_override_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="unknown override 'grid'.*width.*num_objects.*max_steps"):
        envs.make("Navigation5x5", grid=4)


@pytest.mark.parametrize(
    "overrides,message",
    [({"num_objects": 26}, r"num_objects=26 must be an integer in \[2, 25\]"),
     ({"num_objects": 1}, r"num_objects=1"),
     ({"width": 1}, r"width=1 must be an integer of at least 2"),
     ({"max_steps": 0}, r"max_steps=0 must be a positive integer"),
     ({"shape_swap_prob": 1.5}, r"shape_swap_prob=1.5 must lie in \[0, 1\]")],
)
def test_bad_overrides_are_named(overrides, message):
    with pytest.raises(ValueError, match=message):
        envs.make("Navigation5x5", **overrides)


def test_overrides_change_the_grid():
    env, params = envs.make("Navigation5x5", width=4, num_objects=3, max_steps=7)
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (40, 40, 3) and state.positions.shape == (3, 2)
    assert env.action_space(params).n == 8 and int(params.max_steps) == 7


def test_registered_names_cover_the_paper_tasks():
    assert set(PAPER_TASKS) <= set(envs.registered_names())
