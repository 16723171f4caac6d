"""The functional environment interface every task in `envs` follows (gymnax 1.0 style).

An environment object holds only what fixes array shapes (grid size, object count); every
number that may vary between vmapped copies lives in its ``params`` pytree. All methods are
pure functions of their arguments, so they can be jitted, vmapped and scanned::

    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

``step`` resets automatically: when an episode ends, the returned ``obs``/``state`` belong to
a fresh episode, and ``info`` describes the finished one (``final_observation``,
``final_state``, ``episode_return``, ``episode_length``, ``is_success``, ``done``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


class Environment:
    """Base class. Subclasses implement ``default_params``, ``reset_state``, ``step_state``,
    ``observation``, ``render``, ``action_space`` and ``observation_space``; state dataclasses
    carry ``episode_return`` (float32) and ``step`` (int32).

    Keeping the observation apart from the state update means ``step`` computes it once, for
    the state it returns; the finished episode's ``final_observation`` is a separate value
    that XLA drops when a caller does not use it.
    """

    name: str = "Environment"

    @property
    def default_params(self) -> Any:
        raise NotImplementedError

    def reset_state(self, key: jax.Array, params) -> Any:
        """The first state of a new episode."""
        raise NotImplementedError

    def step_state(self, key: jax.Array, state, action, params):
        """One step without auto-reset: ``(state, reward, terminated, truncated, info)``."""
        raise NotImplementedError

    def observation(self, state, params) -> jax.Array:
        raise NotImplementedError

    def render(self, state, params) -> jax.Array:
        raise NotImplementedError

    def action_space(self, params=None):
        raise NotImplementedError

    def observation_space(self, params=None):
        raise NotImplementedError

    def reset_env(self, key: jax.Array, params) -> tuple[jax.Array, Any]:
        state = self.reset_state(key, params)
        return self.observation(state, params), state

    def step_env(self, key: jax.Array, state, action, params):
        """One step without auto-reset: ``(obs, state, reward, terminated, truncated, info)``."""
        state, reward, terminated, truncated, info = self.step_state(key, state, action, params)
        return self.observation(state, params), state, reward, terminated, truncated, info

    def reset(self, key: jax.Array, params=None) -> tuple[jax.Array, Any]:
        params = self.default_params if params is None else params
        return self.reset_env(key, params)

    def step(self, key: jax.Array, state, action, params=None):
        """Step with auto-reset. ``key`` drives the reset of a finished episode."""
        params = self.default_params if params is None else params
        key_step, key_reset = jax.random.split(key)
        final, reward, terminated, truncated, info = self.step_state(
            key_step, state, action, params
        )
        done = jnp.logical_or(terminated, truncated)
        fresh = self.reset_state(key_reset, params)
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, final)
        info = dict(info)
        info.update(
            final_observation=self.observation(final, params),
            final_state=final,
            episode_return=final.episode_return,
            episode_length=final.step,
            done=done,
        )
        return self.observation(state, params), state, reward, terminated, truncated, info
