"""gymnasium adapters over the functional environments.

``gymnasium.make("roca/Navigation5x5-v0")`` gives :class:`GymEnv` (numpy in and out, no
auto-reset, as gymnasium expects); ``gymnasium.make_vec("roca/Navigation5x5-v0", num_envs=N)``
gives :class:`GymVectorEnv`, which steps all N environments in one jitted, vmapped call and
resets finished ones in the same step (``autoreset_mode`` SAME_STEP: the finished episode's
last observation is in ``info["final_obs"]``).

Discrete tasks (Shapes2D) take integers; continuous ones (Object Reaching) take float arrays
of the action box's shape. Both adapters check actions on the host and raise ``ValueError``
for any action outside the space (the functional environments cannot report errors from
jitted code).
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.registry import make
from envs.spaces import Discrete


def _gym_spaces(env, params):
    obs_space = env.observation_space(params)
    single_obs = gymnasium.spaces.Box(0, 255, obs_space.shape, np.uint8)
    act = env.action_space(params)
    if isinstance(act, Discrete):
        single_act = gymnasium.spaces.Discrete(act.n)
    else:
        single_act = gymnasium.spaces.Box(
            np.float32(act.low), np.float32(act.high), act.shape, np.float32
        )
    return single_obs, single_act


def _box_text(space) -> str:
    low, high = float(np.min(space.low)), float(np.max(space.high))
    return f"an array of shape {space.shape} with values in [{low}, {high}]"


def _box_actions(space, actions, shape):
    """``actions`` as float32 of ``shape`` if every entry is finite and inside ``space``,
    else ``None``."""
    try:
        actions = np.asarray(actions, dtype=np.float32)
    except (TypeError, ValueError):
        return None
    if actions.shape != shape or not np.isfinite(actions).all():
        return None
    if (actions < space.low).any() or (actions > space.high).any():
        return None
    return actions


#: ``(task, overrides) -> (env, params, jitted reset_env, jitted step_env)``: a second
#: ``gymnasium.make`` of the same task (the env checker makes several) reuses the compiled
#: functions. The functional environments hold no state, so sharing them is safe.
_COMPILED: dict[str, tuple] = {}


def _compiled(task: str, overrides: dict):
    key = f"{task}:{sorted(overrides.items())!r}"
    if key not in _COMPILED:
        env, params = make(task, **overrides)
        _COMPILED[key] = (env, params, jax.jit(env.reset_env), jax.jit(env.step_env))
    return _COMPILED[key]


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
        self._env, self._params, self._reset, self._step = _compiled(task, overrides)
        self.metadata = dict(type(self).metadata,
                             render_fps=getattr(self._env, "render_fps", 10))
        self.observation_space, self.action_space = _gym_spaces(self._env, self._params)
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
        obs, self._state, reward, terminated, truncated, info = self._step(
            jax.random.key(0), self._state, self._check_action(action), self._params
        )
        self._obs = np.asarray(obs)
        info = {k: bool(info[k]) for k in ("is_success", "touched_distractor") if k in info}
        return self._obs, float(reward), bool(terminated), bool(truncated), info

    def _check_action(self, action) -> jax.Array:
        space = self.action_space
        if isinstance(space, gymnasium.spaces.Discrete):
            if not space.contains(action):
                raise ValueError(
                    f"action {action!r} is outside the action space of {self.task}: "
                    f"an integer in [0, {space.n - 1}] is expected"
                )
            return jnp.int32(action)
        checked = _box_actions(space, action, space.shape)
        if checked is None:
            raise ValueError(f"action {action!r} is outside the action space of {self.task}: "
                             f"{_box_text(space)} is expected")
        return jnp.asarray(checked)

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
        actions = self._check_actions(actions)
        if self._state is None:
            raise RuntimeError(f"{self.task}: call reset() before step()")
        out = self._step(self._key, self._state, actions)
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

    def _check_actions(self, actions) -> jax.Array:
        space = self.single_action_space
        if isinstance(space, gymnasium.spaces.Discrete):
            actions = np.asarray(actions)
            n = space.n
            if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
                raise ValueError(
                    f"actions of shape {actions.shape} and dtype {actions.dtype}: expected "
                    f"{self.num_envs} integers in [0, {n - 1}]"
                )
            bad = (actions < 0) | (actions >= n)
            if bad.any():
                raise ValueError(
                    f"actions {actions[bad].tolist()} (environments "
                    f"{np.flatnonzero(bad).tolist()}) are outside [0, {n - 1}] for {self.task}"
                )
            return jnp.asarray(actions, jnp.int32)
        shape = (self.num_envs, *space.shape)
        checked = _box_actions(space, actions, shape)
        if checked is None:
            raise ValueError(
                f"actions {actions!r} are not {self.num_envs} actions of {self.task} "
                f"(expected shape {shape}), each {_box_text(space)}"
            )
        return jnp.asarray(checked)

    def render(self):
        return None if self._obs is None else self._obs.copy()
