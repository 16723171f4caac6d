"""Shapes2D rendering: masks, colours, painting order and clipping, pixel for pixel."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapes2d_reference import paint_ids, paint_rgb

import envs
from envs.shapes2d import COLORS, MASKS, SHAPE_NAMES

PIXEL_COUNTS = {
    "circle": 80,
    "triangle": 54,
    "square": 100,
    "parallelogram": 46,
    "cross": 36,
    "diamond": 61,
    "pentagon": 73,
    "scalene_triangle": 46,
}


def test_mask_pixel_counts_match_the_reference_table():
    assert {name: int(MASKS[i].sum()) for i, name in enumerate(SHAPE_NAMES)} == PIXEL_COUNTS
    assert MASKS.shape == (9, 11, 11) and MASKS[8].sum() == 0


def test_only_diamond_pentagon_and_scalene_spill_into_the_next_cell():
    spills = [bool(MASKS[s, 10, :].any() or MASKS[s, :, 10].any()) for s in range(8)]
    assert spills == [False, False, False, False, False, True, True, True]


def _single(env, shape, cell):
    """A state where only object 0 is visible, with the given shape at the given cell."""
    n = env.num_objects
    positions = np.zeros((n, 2), np.int32)
    positions[0] = cell
    active = np.zeros(n, bool)
    active[0] = True
    _, state = env.reset(jax.random.key(0))
    return state.replace(
        positions=jnp.asarray(positions),
        active=jnp.asarray(active),
        shapes=state.shapes.at[0].set(shape),
    )


@pytest.mark.parametrize("shape", range(8), ids=SHAPE_NAMES)
@pytest.mark.parametrize("cell", [(0, 0), (2, 2), (4, 4)], ids=["corner", "middle", "far-corner"])
def test_each_mask_is_drawn_at_its_cells_top_left_pixel(shape, cell):
    env, params = envs.make("Navigation5x5")
    state = _single(env, shape, cell)
    image = np.asarray(env.render(state, params))
    expected = np.zeros((50, 50), bool)
    y, x = 10 * cell[0], 10 * cell[1]
    clip = 10 if cell == (4, 4) else 11  # the far corner clips the spilled row/column
    expected[y : y + clip, x : x + clip] = MASKS[shape][:clip, :clip]
    painted = image.any(axis=-1)
    np.testing.assert_array_equal(painted, expected)
    np.testing.assert_array_equal(image[painted], np.broadcast_to(COLORS[0], (painted.sum(), 3)))


def test_circle_pixels_at_the_origin_cell():
    env, params = envs.make("Navigation5x5")
    image = np.asarray(env.render(_single(env, 0, (0, 0)), params))
    assert image[0, 3].tolist() == [228, 26, 28]
    assert image[0, 2].tolist() == [0, 0, 0]
    assert image[5, 0].tolist() == [228, 26, 28]
    assert image[5, 10].tolist() == [0, 0, 0]


@pytest.mark.parametrize("diamond_cell,pentagon_cell", [((3, 3), (3, 4)), ((3, 4), (3, 3))],
                         ids=["later-own-over-earlier-spill", "later-spill-over-earlier-own"])
def test_a_later_index_overwrites_an_earlier_one(diamond_cell, pentagon_cell):
    # Pixel (35, 40) is column 10 of row 5 of the left cell's mask (a spill for the diamond and
    # the pentagon alike) and column 0 of row 5 of the right cell's mask: both shapes paint it.
    # Object 6 (pentagon) is painted after object 5 (diamond), so it wins either way.
    env, params = envs.make("Navigation10x10")
    _, state = env.reset(jax.random.key(0), params)
    positions = np.array([[9, 0], [9, 2], [9, 4], [9, 6], [9, 8], diamond_cell, pentagon_cell,
                          [0, 0]])
    state = state.replace(positions=jnp.asarray(positions, jnp.int32))
    ids = np.asarray(env.object_id_mask(state, params))
    assert ids[35, 40] == 7
    assert ids[35, 39 if diamond_cell == (3, 3) else 41] == 6  # a diamond-only pixel beside it


@pytest.mark.parametrize("task", ["Navigation5x5", "Navigation10x10", "Navigation5x5MultiShape"])
def test_renderer_matches_the_naive_painter_on_random_states(task):
    env, params = envs.make(task)
    keys = jax.random.split(jax.random.key(1), 64)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    # Make the spilling shapes common and remove objects at random to exercise every case.
    k1, k2 = jax.random.split(jax.random.key(2))
    n = env.num_objects
    states = states.replace(
        shapes=jax.random.randint(k1, (64, n), 0, 8),
        active=jax.random.bernoulli(k2, 0.8, (64, n)),
    )
    ids = np.asarray(jax.vmap(env.object_id_mask, in_axes=(0, None))(states, params))
    rgb = np.asarray(jax.vmap(env.render, in_axes=(0, None))(states, params))
    s = jax.tree.map(np.asarray, states)
    for b in range(64):
        ref_ids = paint_ids(s.positions[b], s.active[b], s.shapes[b], env.width)
        np.testing.assert_array_equal(ids[b], ref_ids)
        ref_rgb = paint_rgb(s.positions[b], s.active[b], s.shapes[b], s.colors[b], env.width)
        np.testing.assert_array_equal(rgb[b], ref_rgb)


def test_removed_objects_are_not_drawn(make_state):
    env, params = envs.make("Navigation5x5")
    state = make_state(env, [[0, 0], [1, 1], [2, 2], [3, 3], [4, 4]],
                       active=[True, False, True, True, True])
    ids = np.asarray(env.object_id_mask(state, params))
    assert 2 not in ids
    assert set(np.unique(ids)) == {0, 1, 3, 4, 5}


def test_observation_space_and_dtype():
    for task, size in [("Navigation5x5", 50), ("Navigation10x10", 100), ("Navigation3x3", 30)]:
        env, params = envs.make(task)
        obs, _ = env.reset(jax.random.key(0), params)
        assert obs.shape == (size, size, 3) and obs.dtype == jnp.uint8
        assert env.observation_space(params).shape == (size, size, 3)
