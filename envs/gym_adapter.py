"""gymnasium adapters over the functional environments.

``gymnasium.make("roca/Navigation5x5-v0")`` gives :class:`GymEnv` (numpy in and out, no
auto-reset, as gymnasium expects); ``gymnasium.make_vec("roca/Navigation5x5-v0", num_envs=N)``
gives :class:`GymVectorEnv`, which steps all N environments in one jitted, vmapped call and
resets finished ones in the same step (``autoreset_mode`` SAME_STEP: the finished episode's
last observation is in ``info["final_obs"]``).
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.registry import make


def _gym_spaces(env, params):
    obs_space = env.observation_space(params)
    single_obs = gymnasium.spaces.Box(0, 255, obs_space.shape, np.uint8)
    single_act = gymnasium.spaces.Discrete(env.action_space(params).n)
    return single_obs, single_act


def _seed_to_key(rng: np.random.Generator) -> jax.Array:
    return jax.random.key(int(rng.integers(0, 2**31 - 1)))


class GymEnv(gymnasium.Env):
    """One environment with gymnasium's API; overrides are passed to ``envs.make``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str, render_mode: str | None = None, **overrides):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not one of None, 'rgb_array'")
        self.render_mode = render_mode
        self.task = task
        self._env, self._params = make(task, **overrides)
        self.observation_space, self.action_space = _gym_spaces(self._env, self._params)
        self._reset = jax.jit(self._env.reset_env)
        self._step = jax.jit(self._env.step_env)
        self._state = None
        self._obs = None

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        obs, self._state = self._reset(_seed_to_key(self.np_random), self._params)
        self._obs = np.asarray(obs)
        return self._obs, {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError(f"{self.task}: call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(
                f"action {action!r} is outside the action space of {self.task}: "
                f"an integer in [0, {self.action_space.n - 1}] is expected"
            )
        obs, self._state, reward, terminated, truncated, info = self._step(
            jax.random.key(0), self._state, jnp.int32(action), self._params
        )
        self._obs = np.asarray(obs)
        info = {"is_success": bool(info["is_success"])}
        return self._obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode == "rgb_array":
            return None if self._obs is None else self._obs.copy()
        return None


class GymVectorEnv(VectorEnv):
    """``num_envs`` environments stepped by one jitted ``vmap`` of the functional step."""

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, task: str, render_mode: str | None = None, **overrides):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} must be a positive integer")
        self.num_envs = num_envs
        self.task = task
        self.render_mode = render_mode
        self._env, self._params = make(task, **overrides)
        self.single_observation_space, self.single_action_space = _gym_spaces(
            self._env, self._params
        )
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        env, params = self._env, self._params

        def reset(key):
            keys = jax.random.split(key, num_envs)
            return jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)

        def step(key, state, actions):
            key, sub = jax.random.split(key)
            keys = jax.random.split(sub, num_envs)
            out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, actions, params)
            obs, state, reward, terminated, truncated, info = out
            info = {k: info[k] for k in
                    ("final_observation", "episode_return", "episode_length", "is_success")}
            return key, obs, state, reward, terminated, truncated, info

        self._reset = jax.jit(reset)
        self._step = jax.jit(step)
        self._key = None
        self._state = None
        self._obs = None

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self._key, key = jax.random.split(_seed_to_key(self.np_random))
        obs, self._state = self._reset(key)
        self._obs = np.asarray(obs)
        return self._obs, {}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError(f"{self.task}: call reset() before step()")
        actions = np.asarray(actions)
        n = self.single_action_space.n
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(
                f"actions of shape {actions.shape} and dtype {actions.dtype}: expected "
                f"{self.num_envs} integers in [0, {n - 1}]"
            )
        bad = (actions < 0) | (actions >= n)
        if bad.any():
            raise ValueError(
                f"actions {actions[bad].tolist()} (environments {np.flatnonzero(bad).tolist()}) "
                f"are outside [0, {n - 1}] for {self.task}"
            )
        out = self._step(self._key, self._state, jnp.asarray(actions, jnp.int32))
        self._key, obs, self._state, reward, terminated, truncated, info = out
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        self._obs = np.asarray(obs)
        infos = {}
        if done.any():
            infos = {
                "final_obs": np.asarray(info["final_observation"]),
                "_final_obs": done,
                "episode_return": np.asarray(info["episode_return"]),
                "_episode_return": done,
                "episode_length": np.asarray(info["episode_length"]),
                "_episode_length": done,
                "is_success": np.asarray(info["is_success"]),
                "_is_success": done,
            }
        return self._obs, np.asarray(reward), terminated, truncated, infos

    def render(self):
        return None if self._obs is None else self._obs.copy()
