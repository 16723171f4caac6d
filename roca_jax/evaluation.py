"""Policy evaluation on the functional environments: whole episodes in one jitted call."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

#: ``policy(key, obs, state) -> action`` for one environment (vmapped by the caller).
Policy = Callable[[jax.Array, jax.Array, object], jax.Array]


def run_episodes(env, params, policy: Policy, key: jax.Array, num_episodes: int,
                 max_steps: int | None = None) -> dict[str, jax.Array]:
    """Run ``num_episodes`` episodes in parallel, one per vmapped environment.

    Each environment plays exactly one episode of at most ``max_steps`` steps (default: the
    params' ``max_steps``); steps after its end are ignored. Returns per-episode ``return``,
    ``length`` and ``success`` arrays of shape ``[num_episodes]``. Jit-compatible when
    ``max_steps`` is given.
    """
    if max_steps is None:
        max_steps = int(params.max_steps)
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset_env, in_axes=(0, None))(
        jax.random.split(k_reset, num_episodes), params
    )
    act = jax.vmap(policy)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def body(carry, k):
        obs, state, done, ret, length, success = carry
        k_act, k_env = jax.random.split(k)
        action = act(jax.random.split(k_act, num_episodes), obs, state)
        obs, state, reward, terminated, truncated, info = step(
            jax.random.split(k_env, num_episodes), state, action, params
        )
        live = ~done
        ret = ret + jnp.where(live, reward, 0.0)
        length = length + live.astype(jnp.int32)
        success = success | (live & info.get("is_success", jnp.zeros_like(done)))
        done = done | terminated | truncated
        return (obs, state, done, ret, length, success), None

    zeros = jnp.zeros(num_episodes)
    init = (obs, state, jnp.zeros(num_episodes, bool), zeros,
            jnp.zeros(num_episodes, jnp.int32), jnp.zeros(num_episodes, bool))
    (_, _, _, ret, length, success), _ = jax.lax.scan(
        body, init, jax.random.split(k_run, max_steps)
    )
    return {"return": ret, "length": length, "success": success}


def uniform_random_policy(env, params) -> Policy:
    space = env.action_space(params)

    def policy(key, obs, state):
        del obs, state
        return space.sample(key)

    return policy
