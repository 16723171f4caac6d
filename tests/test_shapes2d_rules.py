"""Shapes2D dynamics on hand-built states: every reward rule and push case, written out.

Layout used throughout: a 5x5 grid, objects 0..3 movable, object 4 the goal.
Actions: 4 * object + direction, direction 0 down, 1 left, 2 up, 3 right.
"""

import jax
import numpy as np
import pytest

import envs

DOWN, LEFT, UP, RIGHT = 0, 1, 2, 3
KEY = jax.random.key(0)


def act(obj, direction):
    return 4 * obj + direction


def step(env, params, state, action):
    _, new, reward, terminated, truncated, info = env.step_env(KEY, state, action, params)
    return new, float(reward), bool(terminated), bool(truncated), info


# Five objects in a column-friendly layout; tests override positions as needed.
BASE = [[2, 2], [0, 0], [0, 4], [4, 0], [4, 4]]


def positions(**moves):
    """BASE with objects moved: positions(o0=(1, 1), o4=(3, 3))."""
    p = [list(x) for x in BASE]
    for name, cell in moves.items():
        p[int(name[1:])] = list(cell)
    return p


@pytest.fixture(params=["Navigation5x5", "PushingNoAgent5x5"])
def either(request):
    return envs.make(request.param)


@pytest.fixture
def nav():
    return envs.make("Navigation5x5")


@pytest.fixture
def push():
    return envs.make("PushingNoAgent5x5")


@pytest.mark.parametrize(
    "direction,expected", [(DOWN, [3, 2]), (LEFT, [2, 1]), (UP, [1, 2]), (RIGHT, [2, 3])]
)
def test_a_move_into_a_free_cell_moves_and_costs_the_step_reward(either, make_state,
                                                                 direction, expected):
    env, params = either
    new, reward, term, trunc, _ = step(env, params, make_state(env, BASE), act(0, direction))
    assert np.asarray(new.positions[0]).tolist() == expected
    assert reward == pytest.approx(-0.01)
    assert not term and not trunc
    assert int(new.step) == 1


@pytest.mark.parametrize("cell,direction", [((4, 2), DOWN), ((2, 0), LEFT), ((0, 2), UP),
                                            ((2, 4), RIGHT)])
def test_moving_into_the_border_is_a_collision(either, make_state, cell, direction):
    env, params = either
    state = make_state(env, positions(o0=cell))
    new, reward, *_ = step(env, params, state, act(0, direction))
    assert np.asarray(new.positions).tolist() == np.asarray(state.positions).tolist()
    assert reward == pytest.approx(-0.11)


def test_navigation_moving_into_a_movable_object_is_a_collision(nav, make_state):
    env, params = nav
    state = make_state(env, positions(o1=(3, 2)))
    new, reward, term, _, _ = step(env, params, state, act(0, DOWN))
    assert np.asarray(new.positions[:2]).tolist() == [[2, 2], [3, 2]]
    assert reward == pytest.approx(-0.11)
    assert not term


def test_navigation_moving_into_the_goal_removes_the_object(nav, make_state):
    env, params = nav
    state = make_state(env, positions(o4=(3, 2)))
    new, reward, term, _, info = step(env, params, state, act(0, DOWN))
    assert reward == pytest.approx(0.99)
    assert np.asarray(new.active).tolist() == [False, True, True, True, True]
    assert np.asarray(new.positions[0]).tolist() == [2, 2]  # removed objects keep their cell
    assert not term and not bool(info["is_success"])


def test_navigation_terminates_with_success_when_the_last_object_reaches_the_goal(nav,
                                                                                  make_state):
    env, params = nav
    state = make_state(env, positions(o4=(2, 3)), active=[True, False, False, False, True])
    new, reward, term, trunc, info = step(env, params, state, act(0, RIGHT))
    assert reward == pytest.approx(0.99)
    assert term and not trunc and bool(info["is_success"])
    assert np.asarray(new.active).tolist() == [False, False, False, False, True]


def test_an_action_on_a_removed_object_does_nothing_but_the_step_reward(either, make_state):
    env, params = either
    state = make_state(env, positions(o4=(3, 2)), active=[False, True, True, True, True])
    new, reward, *_ = step(env, params, state, act(0, DOWN))
    assert reward == pytest.approx(-0.01)
    assert np.asarray(new.positions).tolist() == np.asarray(state.positions).tolist()
    assert np.asarray(new.active).tolist() == [False, True, True, True, True]


def test_removed_objects_do_not_block_moves(nav, make_state):
    env, params = nav
    state = make_state(env, positions(o1=(3, 2)), active=[True, False, True, True, True])
    new, reward, *_ = step(env, params, state, act(0, DOWN))
    assert np.asarray(new.positions[0]).tolist() == [3, 2]
    assert reward == pytest.approx(-0.01)


def test_pushing_moving_into_the_goal_is_a_collision(push, make_state):
    env, params = push
    state = make_state(env, positions(o4=(3, 2)))
    new, reward, *_ = step(env, params, state, act(0, DOWN))
    assert reward == pytest.approx(-0.11)
    assert np.asarray(new.positions[0]).tolist() == [2, 2]
    assert bool(new.active[0])


def test_pushing_a_movable_object_into_a_free_cell_moves_both(push, make_state):
    env, params = push
    state = make_state(env, positions(o1=(3, 2)))
    new, reward, *_ = step(env, params, state, act(0, DOWN))
    assert np.asarray(new.positions[:2]).tolist() == [[3, 2], [4, 2]]
    assert reward == pytest.approx(-0.01)


def test_pushing_a_movable_object_into_the_goal_removes_it_and_the_pusher_takes_its_cell(
    push, make_state
):
    env, params = push
    state = make_state(env, positions(o1=(2, 3), o4=(2, 4), o2=(0, 3)))
    new, reward, term, _, _ = step(env, params, state, act(0, RIGHT))
    assert reward == pytest.approx(0.99)
    assert np.asarray(new.active).tolist() == [True, False, True, True, True]
    assert np.asarray(new.positions[0]).tolist() == [2, 3]
    assert not term


def test_pushing_into_another_movable_object_is_a_collision(push, make_state):
    env, params = push
    state = make_state(env, positions(o1=(1, 2), o2=(0, 2)))
    new, reward, *_ = step(env, params, state, act(0, UP))
    assert reward == pytest.approx(-0.11)
    assert np.asarray(new.positions[:3]).tolist() == [[2, 2], [1, 2], [0, 2]]


def test_pushing_an_object_out_of_the_grid_is_a_collision(push, make_state):
    env, params = push
    state = make_state(env, positions(o0=(2, 1), o1=(2, 0), o3=(4, 1)))
    new, reward, *_ = step(env, params, state, act(0, LEFT))
    assert reward == pytest.approx(-0.11)
    assert np.asarray(new.positions[:2]).tolist() == [[2, 1], [2, 0]]


def test_pushing_terminates_when_one_movable_object_is_left(push, make_state):
    env, params = push
    state = make_state(env, positions(o1=(2, 3), o4=(2, 4)),
                       active=[True, True, False, False, True])
    new, reward, term, trunc, info = step(env, params, state, act(0, RIGHT))
    assert reward == pytest.approx(0.99)
    assert term and not trunc and bool(info["is_success"])


def test_pushing_does_not_terminate_while_two_movable_objects_remain(push, make_state):
    env, params = push
    state = make_state(env, positions(o1=(2, 3), o4=(2, 4)),
                       active=[True, True, True, False, True])
    _, _, term, _, _ = step(env, params, state, act(0, RIGHT))
    assert not term


def test_truncation_after_max_steps_without_termination(make_state):
    env, params = envs.make("Navigation5x5", max_steps=3)
    state = make_state(env, BASE)
    flags = []
    for _ in range(3):
        state, _, term, trunc, _ = step(env, params, state, act(0, LEFT))
        flags.append((term, trunc))
    assert flags == [(False, False), (False, False), (False, True)]
    assert int(state.step) == 3


def test_termination_on_the_last_step_is_not_a_truncation(make_state):
    env, params = envs.make("Navigation5x5", max_steps=1)
    state = make_state(env, positions(o4=(2, 3)), active=[True, False, False, False, True])
    _, _, term, trunc, _ = step(env, params, state, act(0, RIGHT))
    assert term and not trunc


def test_rewards_are_configurable(make_state):
    env, params = envs.make("Navigation5x5", step_reward=0.0, collision_reward=-1.0,
                            goal_reward=5.0)
    _, r_wall, *_ = step(env, params, make_state(env, positions(o0=(4, 2))), act(0, DOWN))
    _, r_goal, *_ = step(env, params, make_state(env, positions(o4=(3, 2))), act(0, DOWN))
    assert (r_wall, r_goal) == (-1.0, 5.0)
