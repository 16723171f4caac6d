"""gymnasium registration, the single-environment adapter and the vector adapter."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.gym_adapter import GymVectorEnv

TASKS = ["Navigation5x5", "PushingNoAgent5x5", "Navigation10x10",
         "Navigation5x5MultiShape", "Navigation5x5MultiColor"]


@pytest.mark.parametrize("task", TASKS)
def test_every_task_passes_the_gymnasium_env_checker(task):
    env = gymnasium.make(f"roca/{task}-v0")
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.uint8 and env.observation_space.contains(obs)


def test_reset_with_a_seed_is_reproducible():
    env = gymnasium.make("roca/Navigation5x5-v0")
    a, _ = env.reset(seed=123)
    b, _ = env.reset(seed=123)
    c, _ = env.reset(seed=124)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("action", [16, -1, 2.5, "up"])
def test_an_action_outside_the_space_raises_a_clear_error(action):
    env = gymnasium.make("roca/Navigation5x5-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"outside the action space of Navigation5x5.*\[0, 15\]"):
        env.step(action)


def test_step_before_reset_is_an_error():
    env = gymnasium.make("roca/Navigation5x5-v0").unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


def test_overrides_pass_through_gymnasium_make():
    env = gymnasium.make("roca/Navigation5x5-v0", max_steps=2)
    env.reset(seed=0)
    truncs = [env.step(1)[3] for _ in range(2)]
    assert truncs == [False, True]


def test_make_vec_gives_one_jitted_vector_env_with_same_step_autoreset():
    vec = gymnasium.make_vec("roca/Navigation5x5-v0", num_envs=8, max_steps=3)
    assert isinstance(vec, GymVectorEnv)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (8, 50, 50, 3) and obs.dtype == np.uint8
    returns = np.zeros(8)
    for _ in range(3):
        obs, reward, term, trunc, info = vec.step(np.full(8, 1))
        returns += reward
        assert reward.shape == (8,)
    done = term | trunc
    assert done.all()  # nothing can reach the goal moving object 0 left for three steps...
    np.testing.assert_allclose(info["episode_return"][info["_episode_return"]],
                               returns[info["_episode_return"]], atol=1e-6)
    assert info["final_obs"].shape == (8, 50, 50, 3)
    assert (info["episode_length"] == 3).all()


def test_vector_env_checks_actions():
    vec = gymnasium.make_vec("roca/Navigation5x5-v0", num_envs=4)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions \[16\] \(environments \[2\]\) are outside"):
        vec.step(np.array([0, 1, 16, 3]))
    with pytest.raises(ValueError, match="expected 4 integers"):
        vec.step(np.array([0, 1]))


def test_import_registers_every_task():
    for name in envs.registered_names():
        assert f"roca/{name}-v0" in gymnasium.registry
