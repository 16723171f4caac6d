"""Policy evaluation on the functional environments: whole episodes in one jitted call."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

#: ``policy(key, obs, state) -> action`` for one environment (vmapped by the caller).
Policy = Callable[[jax.Array, jax.Array, object], jax.Array]


def _no_tally(n: int):
    """Per-episode ``(done, return, length, success, terminal)`` before the first step."""
    return (jnp.zeros(n, bool), jnp.zeros(n), jnp.zeros(n, jnp.int32), jnp.zeros(n, bool),
            jnp.zeros(n, bool))


def _tally(tally, reward, terminated, truncated, info):
    """One step of every episode counted; steps after an episode's end are ignored.
    ``terminal``: the episode ended in a terminal step (not by the time limit)."""
    done, ret, length, success, terminal = tally
    live = ~done
    ret = ret + jnp.where(live, reward, 0.0)
    length = length + live.astype(jnp.int32)
    success = success | (live & info.get("is_success", jnp.zeros_like(done)))
    terminal = terminal | (live & terminated)
    return done | terminated | truncated, ret, length, success, terminal


def _until_all_done(body, init, key: jax.Array, max_steps: int):
    """``body(carry, k) -> (carry, None)`` for step ``t`` with ``k = split(key, max_steps)[t]``,
    as ``lax.scan`` over those keys would run it, but stopping as soon as every episode is
    done (``carry[2]``, the tally's ``done``): the steps a scan would still take change nothing
    that is returned, so the results are the scan's, at the cost of the longest episode
    instead of ``max_steps``. Under ``vmap`` (seeds) it runs until every member is done.
    Returns ``(steps taken, carry)``."""
    keys = jax.random.split(key, max_steps)

    def cond(loop):
        t, carry = loop
        return (t < max_steps) & ~jnp.all(carry[2])

    def step(loop):
        t, carry = loop
        carry, _ = body(carry, keys[t])
        return t + 1, carry

    return jax.lax.while_loop(cond, step, (jnp.int32(0), init))


def run_episodes(env, params, policy: Policy, key: jax.Array, num_episodes: int,
                 max_steps: int | None = None) -> dict[str, jax.Array]:
    """Run ``num_episodes`` episodes in parallel, one per vmapped environment.

    Each environment plays exactly one episode of at most ``max_steps`` steps (default: the
    params' ``max_steps``); steps after its end are ignored. Returns per-episode ``return``,
    ``length``, ``success`` and ``timed_out`` arrays of shape ``[num_episodes]``
    (``timed_out``: no terminal step ended the episode; it ran to the time limit or to
    ``max_steps``), and ``steps``, how many steps were taken: the longest episode's length,
    since the run stops once every episode has ended. Jit-compatible when ``max_steps`` is
    given.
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
        obs, state, *tally = carry
        k_act, k_env = jax.random.split(k)
        action = act(jax.random.split(k_act, num_episodes), obs, state)
        obs, state, reward, terminated, truncated, info = step(
            jax.random.split(k_env, num_episodes), state, action, params
        )
        return (obs, state, *_tally(tuple(tally), reward, terminated, truncated, info)), None

    init = (obs, state, *_no_tally(num_episodes))
    steps, (_, _, _, ret, length, success, terminal) = _until_all_done(body, init, k_run,
                                                                       max_steps)
    return {"return": ret, "length": length, "success": success, "timed_out": ~terminal,
            "steps": steps}


#: ``observe(key, obs [E, ...], state, memory) -> memory`` for a batch of environments, with
#: ``memory=None`` at the first step (e.g. SLATE slots pre-initialised from the last step's).
Observe = Callable[[jax.Array, jax.Array, object, object], object]
#: ``act(key, memory) -> actions [E, ...]`` for the batch.
BatchPolicy = Callable[[jax.Array, object], jax.Array]


#: ``step_stats(memory, action, reward, next_memory) -> {name: [E]}`` for one step of the
#: batch: per-environment numbers summed over each episode's steps.
StepStats = Callable[[object, jax.Array, jax.Array, object], dict]


def run_encoded_episodes(env, params, observe: Observe, act: BatchPolicy, key: jax.Array,
                         num_episodes: int, max_steps: int | None = None,
                         discount: float | None = None,
                         step_stats: StepStats | None = None) -> dict[str, jax.Array]:
    """:func:`run_episodes` for a policy that reads a batched, stateful encoding of the
    observations: ``memory = observe(k, obs, state, None)`` after the resets, then each step
    ``action = act(k, memory)``, step, ``memory = observe(k, obs, state, memory)``. Both see
    all ``num_episodes`` environments at once (one encoder call per step). Same outputs as
    :func:`run_episodes`; steps after an episode's end are ignored. Also ``first``, the
    memory of the episodes' first observations, with ``discount`` (gamma) the per-episode
    ``discounted_return``, ``sum_t gamma^t r_t``, and with ``step_stats`` the per-episode sums
    of its numbers over the episode's steps, ``stats`` (a step's ``next_memory`` is the
    observation that step ended in, the terminal one included)."""
    if max_steps is None:
        max_steps = int(params.max_steps)
    k_reset, k_first, k_run = jax.random.split(key, 3)
    obs, state = jax.vmap(env.reset_env, in_axes=(0, None))(
        jax.random.split(k_reset, num_episodes), params
    )
    first = observe(k_first, obs, state, None)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    gamma = 0.0 if discount is None else discount

    def body(carry, k):
        memory, state, done, ret, length, success, terminal, disc, scale, sums = carry
        k_act, k_env, k_obs = jax.random.split(k, 3)
        action = act(k_act, memory)
        obs, state, reward, terminated, truncated, info = step(
            jax.random.split(k_env, num_episodes), state, action, params
        )
        previous, memory = memory, observe(k_obs, obs, state, memory)
        disc = disc + jnp.where(done, 0.0, scale * reward)
        if step_stats is not None:
            now = step_stats(previous, action, reward, memory)
            sums = {name: sums[name] + jnp.where(done, 0.0, now[name]) for name in sums}
        done, ret, length, success, terminal = _tally(
            (done, ret, length, success, terminal), reward, terminated, truncated, info)
        return (memory, state, done, ret, length, success, terminal, disc, scale * gamma,
                sums), None

    sums = {}
    if step_stats is not None:  # the names, from a trace of one step that is not run
        zero = jnp.zeros(num_episodes)
        shapes = jax.eval_shape(lambda m: step_stats(m, act(k_run, m), zero, m), first)
        sums = {name: jnp.zeros(num_episodes) for name in shapes}
    init = (first, state, *_no_tally(num_episodes), jnp.zeros(num_episodes), jnp.float32(1.0),
            sums)
    steps, (_, _, _, ret, length, success, terminal, disc, _, sums) = _until_all_done(
        body, init, k_run, max_steps)
    out = {"return": ret, "length": length, "success": success, "timed_out": ~terminal,
           "steps": steps, "first": first}
    if discount is not None:
        out["discounted_return"] = disc
    if step_stats is not None:
        out["stats"] = sums
    return out


def unseen_distractor_colors(params) -> jax.Array | None:
    """Distractor colours an Object Reaching agent never saw in training, for the paper's
    out-of-distribution success rate; None for tasks without distractor colours.

    The paper does not list its unseen colours. Here they are the distractor colours of the
    other colour schemes (``envs.object_reaching.COLOR_SCHEMES``) that the trained palette
    and target lack: VOYC-trained agents meet green and red distractors, BGYR-trained ones
    orange and cyan (yellow is in both palettes). The palette is passed as the params'
    ``distractor_colors``, drawn per distractor as in training."""
    if not hasattr(params, "distractor_colors"):
        return None
    import numpy as np

    from envs.object_reaching import COLOR_SCHEMES

    palette = np.asarray(params.distractor_colors, np.float32)
    seen = np.concatenate([palette, np.asarray(params.target_color, np.float32)[None]])
    unseen = []
    for _, distractors in COLOR_SCHEMES.values():
        for colour in np.asarray(distractors, np.float32):
            new = not np.any(np.all(np.abs(seen - colour) < 1e-3, axis=-1))
            if new and not any(np.allclose(colour, u, atol=1e-3) for u in unseen):
                unseen.append(colour)
    if not unseen:
        return None
    return jnp.asarray(np.stack(unseen))


def unseen_colour_params(params, episodes: int):
    """``params`` with :func:`unseen_distractor_colors` as the distractor palette, for the
    ``episodes`` greedy episodes of the out-of-distribution success rate; None when the task
    has no distractor colours or ``episodes`` is 0."""
    unseen = unseen_distractor_colors(params)
    if unseen is None or episodes <= 0:
        return None
    return params.replace(distractor_colors=unseen)


def uniform_random_policy(env, params) -> Policy:
    space = env.action_space(params)

    def policy(key, obs, state):
        del obs, state
        return space.sample(key)

    return policy
