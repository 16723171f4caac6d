"""A scripted Object Reaching controller and a rollout helper that needs no rendering.

:func:`scripted_policy` reads the ground truth from the state (it is a reference solution, not
a learner): it solves the inverse kinematics of finger_120 for a waypoint with damped least
squares on the closed-form forward kinematics, and emits that joint target as a normalised
action. The waypoint approaches the target cube from above: high (``hover_height``) while
the fingertip is far from the cube's vertical axis, lower as it closes in, so the transit
stays above every touch region (``mean |d| < 0.021`` needs ``|dz| < 0.063``) and the final
descent stays inside the target's column, away from the distractors.

Everything is jittable and vmappable; :func:`rollout` runs whole episodes in one ``lax.scan``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from envs.object_reaching import ACTION_HIGH, ACTION_LOW, ObjectReaching, ObjectReachingState

#: ``policy(key, state) -> action (3,)`` for one environment.
StatePolicy = Callable[[jax.Array, ObjectReachingState], jax.Array]


def solve_ik(env: ObjectReaching, qpos, goal, iterations: int = 12, damping: float = 0.02):
    """Joint angles ``(3,)`` that put finger_120's fingertip at ``goal (3,)``.

    Damped least squares from ``qpos``: ``q += J^T (J J^T + damping^2 I)^-1 (goal - tip(q))``,
    each iterate clipped to the action bounds, ``iterations`` times. Starting from the
    current configuration keeps the solution on the current elbow branch.
    """
    low, high = jnp.asarray(ACTION_LOW), jnp.asarray(ACTION_HIGH)
    eye = jnp.eye(3, dtype=jnp.float32)

    def iterate(q, _):
        error = goal - env.fingertip(q)
        jac = jax.jacfwd(env.fingertip)(q)
        step = jac.T @ jnp.linalg.solve(jac @ jac.T + damping**2 * eye, error)
        return jnp.clip(q + step, low, high), None

    q, _ = jax.lax.scan(iterate, jnp.clip(jnp.asarray(qpos, jnp.float32), low, high), None,
                        iterations)
    return q


def scripted_policy(env: ObjectReaching, hover_height: float = 0.09,
                    touch_height: float = 0.025, align_radius: float = 0.01,
                    hover_radius: float = 0.04, max_step: float = 0.03,
                    lift_qpos=(-1.57, 1.2, -3.0), lift_steps: int = 4,
                    ready_qpos=(0.0, 0.9, -1.7), iterations: int = 12) -> StatePolicy:
    """The controller described in the module docstring, as ``policy(key, state) -> action``.

    The waypoint height above the target's centre falls linearly from ``hover_height`` to
    ``touch_height`` as the fingertip's horizontal distance to the target shrinks from
    ``hover_radius`` to ``align_radius``; that continuous schedule cannot chatter between
    two goals. Each step moves the goal at most ``max_step`` metres from the fingertip, so
    consecutive joint targets stay close and the fingertip follows nearly straight lines.
    While the finger is still folded near its raised pose (joint 2 below -2.5 rad, where the
    Jacobian is poorly conditioned) it moves in joint space: for the first ``lift_steps``
    steps to ``lift_qpos`` (joint 1 first, which swings finger_120 clear of the two raised
    fingers; the model does not collide fingers, and a direct swing would pass through
    them), then to ``ready_qpos``. That path stays above every touch region.
    """
    lift = jnp.asarray(lift_qpos, jnp.float32)
    ready = jnp.asarray(ready_qpos, jnp.float32)

    def policy(key, state: ObjectReachingState):
        del key
        cube = state.cube_pos[state.target]
        tip = env.fingertip(state.qpos)
        off_axis = jnp.linalg.norm(tip[:2] - cube[:2])
        ramp = jnp.clip((off_axis - align_radius) / (hover_radius - align_radius), 0.0, 1.0)
        height = touch_height + (hover_height - touch_height) * ramp
        delta = cube + jnp.array([0.0, 0.0, 1.0]) * height - tip
        distance = jnp.linalg.norm(delta)
        goal = tip + delta * jnp.minimum(1.0, max_step / jnp.maximum(distance, 1e-9))
        target = solve_ik(env, state.qpos, goal, iterations)
        folded = state.qpos[2] < -2.5
        target = jnp.where(folded, jnp.where(state.step < lift_steps, lift, ready), target)
        return env.joint_target_to_action(target)

    return policy


def uniform_policy(env: ObjectReaching) -> StatePolicy:
    """Uniformly random actions in ``[-1, 1]^3``."""
    space = env.action_space()

    def policy(key, state):
        del state
        return space.sample(key)

    return policy


def rollout(env: ObjectReaching, params, policy: StatePolicy, key: jax.Array,
            num_episodes: int, max_steps: int | None = None,
            keep_states: bool = False) -> dict[str, jax.Array]:
    """``num_episodes`` vmapped episodes of at most ``max_steps`` (default the params') steps.

    Uses ``step_state`` (no images are rendered). Returns per episode ``success``,
    ``touched_distractor`` (bool), ``length`` (int32) and ``return`` (float32), each
    ``[num_episodes]``; with ``keep_states`` also ``states``, the state before every step
    (a state pytree with leading axes ``[max_steps, num_episodes]``). Jittable when
    ``max_steps`` is given.
    """
    if max_steps is None:
        max_steps = int(params.max_steps)
    k_reset, k_run = jax.random.split(key)
    states = jax.vmap(env.reset_state, in_axes=(0, None))(
        jax.random.split(k_reset, num_episodes), params)
    act = jax.vmap(policy)
    step = jax.vmap(env.step_state, in_axes=(0, 0, 0, None))
    done = jnp.zeros(num_episodes, bool)
    init = (states, done, done, done, jnp.zeros(num_episodes, jnp.int32),
            jnp.zeros(num_episodes, jnp.float32))

    def body(carry, k):
        states, done, success, distractor, length, ret = carry
        k_act, k_env = jax.random.split(k)
        actions = act(jax.random.split(k_act, num_episodes), states)
        new, reward, terminated, truncated, info = step(
            jax.random.split(k_env, num_episodes), states, actions, params)
        live = ~done
        success = success | (live & info["is_success"])
        distractor = distractor | (live & info["touched_distractor"])
        length = length + live.astype(jnp.int32)
        ret = ret + jnp.where(live, reward, 0.0)
        done = done | terminated | truncated
        return (new, done, success, distractor, length, ret), (states if keep_states else None)

    carry, history = jax.lax.scan(body, init, jax.random.split(k_run, max_steps))
    _, _, success, distractor, length, ret = carry
    out = {"success": success, "touched_distractor": distractor, "length": length,
           "return": ret}
    if keep_states:
        out["states"] = history
    return out
