"""Object Reaching (MJX TriFinger): spaces, reset distribution, touch rule, physics, renderer,
scripted controller, registry and gymnasium adapter.

Compiled functions are shared through module fixtures: every distinct program that contains
the MJX step costs seconds of XLA compilation on the CPU, so every test that steps the
environment goes through one jitted ``vmap(env.step)`` over ``BATCH`` worlds (a single state
is broadcast to all of them and world 0 read back).
"""

import gymnasium
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.object_reaching import (
    ACTION_HIGH,
    ACTION_LOW,
    BGYR,
    FIRST_CUBE_ID,
    RAISED_QPOS,
    ROBOT_ID,
    TABLE_ID,
    VOYC,
    ObjectReaching,
    ObjectReachingState,
    load_model,
    mj_ray_image,
)
from envs.object_reaching_scripted import scripted_policy

BATCH = 32

HOLD_QPOS = np.array([0.0, 0.9, -1.7], np.float32)
#: Far from every fingertip position the tests use.
FAR_CUBES = [[-0.12, -0.1, 0.0325], [-0.12, 0.1, 0.0325], [0.12, -0.12, 0.0325],
             [-0.02, -0.14, 0.0325]]


@pytest.fixture(scope="module")
def reaching():
    return envs.make("ObjectReaching")


@pytest.fixture(scope="module")
def vstep(reaching):
    """``env.step`` over ``BATCH`` worlds (keys, states and actions batched)."""
    env, _ = reaching
    return jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))


@pytest.fixture(scope="module")
def step(vstep):
    """One environment's ``env.step`` through the batched program."""

    def single(key, state, action, params):
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (BATCH, *jnp.shape(x))), state)
        actions = jnp.broadcast_to(jnp.asarray(action, jnp.float32), (BATCH, 3))
        out = vstep(jax.random.split(key, BATCH), batch, actions, params)
        return jax.tree.map(lambda x: x[0], out)

    return single


@pytest.fixture(scope="module")
def reset(reaching):
    env, _ = reaching
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def flat_env():
    """One ray per pixel, so each pixel shows exactly one surface."""
    return ObjectReaching(supersample=1)


def hand_state(qpos=HOLD_QPOS, cube_pos=FAR_CUBES, target=0, qvel=(0.0, 0.0, 0.0), step=0):
    colours = np.array([VOYC[1][k % 3] for k in range(4)], np.float32)
    colours[target] = VOYC[0]
    return ObjectReachingState(
        qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32),
        cube_pos=jnp.asarray(cube_pos, jnp.float32), cube_colors=jnp.asarray(colours),
        target=jnp.int32(target), step=jnp.int32(step), episode_return=jnp.float32(0.0),
    )


def hold_action():
    return ObjectReaching.joint_target_to_action(HOLD_QPOS)


@pytest.fixture(scope="module")
def reset_batch(reaching):
    """``reset(params, seed)``: 3000 reset states, one compilation for every params value."""
    env, _ = reaching
    fn = jax.jit(jax.vmap(env.reset_state, in_axes=(0, None)))
    return lambda params, seed=0: fn(jax.random.split(jax.random.key(seed), 3000), params)


@pytest.fixture(scope="module")
def resets(reaching, reset_batch):
    return reset_batch(reaching[1])


# --------------------------------------------------------------------------- spaces, reset
def test_spaces_params_and_state_shapes(reaching, reset, step):
    env, params = reaching
    assert env.observation_space(params).shape == (64, 64, 3)
    assert env.observation_space(params).dtype == jnp.uint8
    space = env.action_space(params)
    assert (space.shape, space.low, space.high) == ((3,), -1.0, 1.0)
    assert not hasattr(env, "num_actions")  # continuous: the trainer checks this attribute
    assert (int(params.max_steps), float(params.success_reward)) == (100, 1.0)
    assert float(params.touch_threshold) == pytest.approx(0.021)
    obs, state = reset(jax.random.key(0), params)
    assert obs.shape == (64, 64, 3) and obs.dtype == jnp.uint8
    shapes = {k: (v.shape, v.dtype) for k, v in vars(state).items()}
    assert shapes == {
        "qpos": ((3,), jnp.float32), "qvel": ((3,), jnp.float32),
        "cube_pos": ((4, 3), jnp.float32), "cube_colors": ((4, 3), jnp.float32),
        "target": ((), jnp.int32), "step": ((), jnp.int32),
        "episode_return": ((), jnp.float32),
    }
    obs, state, reward, term, trunc, info = step(jax.random.key(1), state, space.sample(
        jax.random.key(2)), params)
    assert obs.shape == (64, 64, 3) and reward.dtype == jnp.float32
    assert set(info) >= {"is_success", "touched_distractor", "final_observation", "done"}


def test_reset_starts_raised(reaching, resets):
    env, params = reaching
    states = resets
    np.testing.assert_array_equal(states.qpos, np.tile(RAISED_QPOS, (3000, 1)))
    assert RAISED_QPOS.tolist() == pytest.approx([-1.57, 0.074, -3.0])
    assert not np.asarray(states.qvel).any() and not np.asarray(states.step).any()
    tip = np.asarray(env.fingertip(states.qpos[0]))
    np.testing.assert_allclose(tip, [0.018396, -0.014338, 0.280547], atol=1e-5)
    assert np.asarray(jax.vmap(env.touch_distances)(states)).min() > 0.08


def test_cube_placement_rule(resets):
    pos = np.asarray(resets.cube_pos)
    np.testing.assert_allclose(pos[..., 2], 0.0325)
    xy = pos[..., :2]
    radius = np.linalg.norm(xy, axis=-1)
    angle = np.arctan2(xy[..., 1], xy[..., 0])
    assert radius.max() <= 0.15 + 1e-6
    assert angle.min() > -3.14 - 1e-6 and angle.max() < 0.785 + 1e-6
    gaps = np.abs(xy[:, :, None] - xy[:, None, :]).max(-1)  # Chebyshev distance per pair
    gaps[:, np.arange(4), np.arange(4)] = np.inf
    assert gaps.min() > 0.065
    # Cube 0 is drawn before any rejection: uniform over the sector's area, so r^2 / 0.15^2
    # and the angle are uniform.
    np.testing.assert_allclose(np.mean(radius[:, 0] < 0.15 / np.sqrt(2)), 0.5, atol=0.03)
    np.testing.assert_allclose(np.mean(radius[:, 0] < 0.075), 0.25, atol=0.03)
    np.testing.assert_allclose(angle[:, 0].mean(), (-3.14 + 0.785) / 2, atol=0.06)


def test_target_is_uniform_and_coloured_violet_with_voyc_distractors(resets):
    states = resets
    target = np.asarray(states.target)
    np.testing.assert_allclose(np.bincount(target, minlength=4) / 3000, 0.25, atol=0.03)
    colours = np.asarray(states.cube_colors)
    np.testing.assert_allclose(colours[np.arange(3000), target], np.tile(VOYC[0], (3000, 1)))
    palette = np.asarray(VOYC[1], np.float32)
    others = colours[np.arange(4)[None] != target[:, None]]  # (3000 * 3, 3)
    which = np.argmin(np.abs(others[:, None] - palette[None]).sum(-1), axis=1)
    np.testing.assert_allclose(palette[which], others)
    np.testing.assert_allclose(np.bincount(which) / len(which), 1 / 3, atol=0.02)
    repeats = [len({tuple(c) for c in row}) < 3 for row in others.reshape(3000, 3, 3)]
    np.testing.assert_allclose(np.mean(repeats), 1 - 6 / 27, atol=0.03)  # independent draws


def test_bgyr_and_unseen_distractor_colours(reset_batch):
    def rounded(colours):
        return {tuple(round(float(x), 3) for x in c) for c in np.asarray(colours).reshape(-1, 3)}

    _, params = envs.make("ObjectReachingBGYR")
    states = reset_batch(params)
    target = np.asarray(states.target)
    np.testing.assert_allclose(states.cube_colors[np.arange(3000), target],
                               np.tile([0, 0, 1], (3000, 1)))
    assert rounded(states.cube_colors) == {tuple(c) for c in [BGYR[0], *BGYR[1]]}
    unseen = [[1.0, 1.0, 1.0], [0.5, 0.5, 0.5], [0.2, 0.4, 0.6]]
    _, params = envs.make("ObjectReaching", distractor_colors=unseen)
    states = reset_batch(params)
    assert rounded(states.cube_colors) == {tuple(c) for c in [VOYC[0], *unseen]}


def test_same_key_same_episode_and_different_keys_differ(reaching, reset, step):
    env, params = reaching
    (obs_a, a), (obs_b, b), (_, c) = (reset(jax.random.key(k), params) for k in (7, 7, 8))
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(a.cube_pos, b.cube_pos)
    assert not np.array_equal(a.cube_pos, c.cube_pos)
    action = jnp.array([0.3, -0.2, 0.6])
    out_a = step(jax.random.key(3), a, action, params)
    out_b = step(jax.random.key(3), b, action, params)
    for x, y in zip(jax.tree.leaves(out_a), jax.tree.leaves(out_b), strict=True):
        np.testing.assert_array_equal(x, y)


# -------------------------------------------------------------------------------- physics
def test_fixed_fingers_and_kinematics_match_mujoco(reaching):
    env, _ = reaching
    model = load_model()
    data = mujoco.MjData(model)
    assert model.nq == 3 and model.nu == 3  # only finger_120 has joints
    for q in np.random.default_rng(0).uniform(ACTION_LOW, ACTION_HIGH, (5, 3)):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(env.fingertip(jnp.asarray(q, jnp.float32)),
                                   data.site("tip_120").xpos, atol=1e-6)
        frames = env.link_frames(jnp.asarray(q, jnp.float32))
        for (pos, rot), name in zip(frames, ["upper_link_120", "middle_link_120",
                                             "lower_link_120"], strict=True):
            np.testing.assert_allclose(pos, data.body(name).xpos, atol=1e-6)
            np.testing.assert_allclose(rot, data.body(name).xmat.reshape(3, 3), atol=1e-6)
    for tip in ("tip_0", "tip_240"):  # the welded fingers sit at the raised pose
        np.testing.assert_allclose(data.site(tip).xpos[2], 0.280547, atol=1e-5)


def test_step_matches_mujoco_with_the_pd_law(reaching, step):
    env, params = reaching
    model, data = load_model(), mujoco.MjData(load_model())
    kp, kd, skd = np.array([10.0] * 3), np.array([0.1, 0.3, 0.001]), np.array([0.08, 0.08, 0.04])
    state = hand_state(qpos=[0.2, 0.5, -1.0], qvel=[1.0, -2.0, 3.0])
    action = np.array([0.4, -0.7, 0.9], np.float32)
    target = np.asarray(env.action_to_joint_target(action), np.float64)
    data.qpos[:], data.qvel[:] = np.asarray(state.qpos), np.asarray(state.qvel)
    assert model.opt.timestep == pytest.approx(0.004)
    for _ in range(10):  # 10 physics steps of 4 ms per action
        torque = np.clip(kp * (target - data.qpos) - kd * data.qvel, -0.36, 0.36)
        data.ctrl[:] = np.clip(torque - skd * data.qvel, -0.36, 0.36)
        mujoco.mj_step(model, data)
    _, new, *_ = step(jax.random.key(0), state, action, params)
    np.testing.assert_allclose(new.qpos, data.qpos, atol=2e-4)
    np.testing.assert_allclose(new.qvel, data.qvel, atol=5e-3)


def test_actions_map_linearly_to_the_joint_bounds(reaching, step):
    env, params = reaching
    to_target = env.action_to_joint_target
    np.testing.assert_allclose(to_target(-jnp.ones(3)), [-1.57, -1.2, -3.0], atol=1e-6)
    np.testing.assert_allclose(to_target(jnp.ones(3)), [1.0, 1.57, 3.0], atol=1e-6)
    np.testing.assert_allclose(to_target(jnp.zeros(3)), [-0.285, 0.185, 0.0], atol=1e-6)
    # Out of range: clipped; not finite: the centre.
    np.testing.assert_allclose(to_target(jnp.array([5.0, -5.0, jnp.nan])), [1.0, -1.2, 0.0],
                               atol=1e-6)
    np.testing.assert_allclose(env.joint_target_to_action(to_target(jnp.array([0.3, -0.6, 0.9]))),
                               [0.3, -0.6, 0.9], atol=1e-6)
    # Holding an action, the PD controller brings the joints to its target.
    action = jnp.array([0.5, 0.2, -0.4])
    state = hand_state(qpos=RAISED_QPOS)
    for k in range(20):
        _, state, _, term, _, _ = step(jax.random.key(k), state, action, params)
        assert not bool(term)
    np.testing.assert_allclose(state.qpos, to_target(action), atol=0.03)
    assert np.abs(np.asarray(state.qvel)).max() < 0.05


def test_an_action_of_the_wrong_shape_is_an_error(reaching):
    env, params = reaching
    with pytest.raises(ValueError, match=r"action of shape \(4,\).*expects shape \(3,\)"):
        env.step_state(jax.random.key(0), hand_state(), jnp.zeros(4), params)


# ----------------------------------------------------------------------------- touch rule
def _tip_after_hold_step(env, params, step):
    _, state, _, term, _, _ = step(jax.random.key(0), hand_state(), hold_action(), params)
    assert not bool(term)
    return np.asarray(env.fingertip(state.qpos))


def test_touching_the_target_rewards_terminates_and_succeeds(reaching, step):
    env, params = reaching
    tip = _tip_after_hold_step(env, params, step)
    cubes = np.array(FAR_CUBES)
    cubes[2] = tip + [0.02, -0.02, 0.02]  # mean |d| = 0.020 < 0.021
    obs, new, reward, term, trunc, info = step(jax.random.key(0), hand_state(
        cube_pos=cubes, target=2), hold_action(), params)
    assert float(reward) == 1.0 and bool(term) and not bool(trunc)
    assert bool(info["is_success"]) and not bool(info["touched_distractor"])
    assert float(info["episode_return"]) == 1.0 and int(info["episode_length"]) == 1
    # Auto-reset: a fresh raised episode; the touch is in the final state.
    assert int(new.step) == 0 and float(new.episode_return) == 0.0
    np.testing.assert_array_equal(new.qpos, RAISED_QPOS)
    np.testing.assert_allclose(info["final_state"].cube_pos[2], cubes[2], atol=1e-7)
    np.testing.assert_array_equal(obs, env.render(new, params))


def test_touching_a_distractor_first_terminates_without_reward(reaching, step):
    env, params = reaching
    tip = _tip_after_hold_step(env, params, step)
    cubes = np.array(FAR_CUBES)
    cubes[1] = tip + [-0.01, 0.01, -0.03]
    _, _, reward, term, trunc, info = step(jax.random.key(0), hand_state(
        cube_pos=cubes, target=3), hold_action(), params)
    assert float(reward) == 0.0 and bool(term) and not bool(trunc)
    assert not bool(info["is_success"]) and bool(info["touched_distractor"])


def test_just_outside_the_threshold_is_no_touch(reaching, step):
    env, params = reaching
    tip = _tip_after_hold_step(env, params, step)
    cubes = np.array(FAR_CUBES)
    cubes[0] = tip + [0.022, 0.022, -0.022]  # mean |d| = 0.022
    _, new, reward, term, trunc, info = step(jax.random.key(0), hand_state(
        cube_pos=cubes, target=0), hold_action(), params)
    assert float(reward) == 0.0 and not bool(term) and not bool(trunc)
    np.testing.assert_allclose(env.touch_distances(new)[0], 0.022, atol=1e-6)


def test_truncation_at_max_steps_then_auto_reset(reaching, step):
    _, params = envs.make("ObjectReaching", max_steps=3)
    assert int(params.max_steps) == 3  # params are traced: the compiled step is reused
    state = hand_state()
    truncs = []
    for k in range(3):
        _, state, reward, term, trunc, info = step(jax.random.key(k), state, hold_action(),
                                                   params)
        truncs.append(bool(trunc))
        assert not bool(term) and float(reward) == 0.0
    assert truncs == [False, False, True] and bool(info["done"])
    assert int(info["episode_length"]) == 3 and int(state.step) == 0
    np.testing.assert_array_equal(state.qpos, RAISED_QPOS)


# ------------------------------------------------------------------------------- renderer
def _mj_ray_ids(env, state):
    """Object id per pixel centre from MuJoCo's own ray caster on the same model and state."""
    return mj_ray_image(env, state)[0]


def test_object_ids_agree_with_mujoco_ray_casting(reaching, resets):
    env, params = reaching
    states = jax.tree.map(lambda x: x[100:108], resets)
    qpos = jax.random.uniform(jax.random.key(4), (8, 3), minval=ACTION_LOW, maxval=ACTION_HIGH)
    states = states.replace(qpos=qpos)
    masks = np.asarray(jax.jit(jax.vmap(env.object_id_mask, in_axes=(0, None)))(states, params))
    seen = set()
    for b in range(8):
        state = jax.tree.map(lambda x, b=b: x[b], states)
        expected = _mj_ray_ids(env, state)
        assert (masks[b] == expected).mean() >= 0.995, b
        seen |= set(np.unique(expected).tolist())
    assert seen == {0, 1, 2, 3, 4, 5}


def test_camera_matches_the_reference(flat_env):
    camera = flat_env.camera
    np.testing.assert_allclose(camera["position"], [0.0, -0.3, 0.519615], atol=1e-5)
    np.testing.assert_allclose(camera["rotation"][:, 1], [0.0, 0.866025, 0.5], atol=1e-5)  # up
    np.testing.assert_allclose(-camera["rotation"][:, 2], [0.0, 0.5, -0.866025], atol=1e-5)
    assert camera["fovy"] == 60.0


def test_image_colours_follow_the_id_mask_and_faces_are_shaded_apart(flat_env):
    env = flat_env
    params = env.default_params
    cubes = [[0.08, 0.0, 0.0325], [-0.08, 0.0, 0.0325], [0.0, -0.1, 0.0325],
             [-0.09, -0.11, 0.0325]]
    state = hand_state(qpos=[0.3, 0.8, -1.5], cube_pos=cubes, target=1)
    image = np.asarray(env.render(state, params)).astype(int)
    ids = np.asarray(env.object_id_mask(state, params))
    table = image[ids == TABLE_ID]
    np.testing.assert_array_equal(np.unique(table, axis=0), [[79, 69, 64]])  # (0.31, 0.27, 0.25)
    for k in range(4):
        colour = np.asarray(state.cube_colors[k])
        shades = {tuple(c) for c in image[ids == FIRST_CUBE_ID + k].tolist()}
        assert 2 <= len(shades) <= 3  # top, front and one side face at most
        scale = [np.round(np.array(c) / 255 / np.maximum(colour, 1e-6), 2) for c in shades]
        assert max(s.max() for s in scale) == pytest.approx(1.0, abs=0.01)  # the top face
    robot = image[ids == ROBOT_ID]
    assert len({tuple(c) for c in robot.tolist()}) > 20  # smooth shading on the links
    assert (robot[:, 0] == robot[:, 1]).mean() > 0.9  # grey


def test_render_under_jit_vmap_and_scan(reaching, resets):
    env, params = reaching
    states = jax.tree.map(lambda x: x[:2], resets)

    def frames(states):
        def body(s, dq):
            s = s.replace(qpos=s.qpos + dq)
            return s, jax.vmap(env.render, in_axes=(0, None))(s, params)
        return jax.lax.scan(body, states, jnp.full((3, 2, 3), 0.2))[1]

    out = jax.jit(frames)(states)
    assert out.shape == (3, 2, 64, 64, 3) and out.dtype == jnp.uint8
    assert not np.array_equal(out[0], out[2])


def test_object_features(reaching):
    env, params = reaching
    state = hand_state(target=2)
    f = np.asarray(env.object_features(state, params))
    assert f.shape == (5, 13)
    tip = np.asarray(env.fingertip(state.qpos))
    np.testing.assert_allclose(f[0, :3], tip / 0.15, atol=1e-6)
    np.testing.assert_allclose(f[0, 6:10], [1.0, *(HOLD_QPOS / np.pi)], atol=1e-6)
    np.testing.assert_allclose(f[1:, :3], np.array(FAR_CUBES) / 0.15, atol=1e-6)
    np.testing.assert_allclose(f[3, 3:6], VOYC[0])
    assert not f[1:, 6:].any()


# -------------------------------------------------------------------------------- scripted
def test_scripted_controller_reaches_the_target(reaching, resets, vstep):
    env, params = reaching
    act = jax.jit(jax.vmap(scripted_policy(env)))
    states = jax.tree.map(lambda x: x[:BATCH], resets)
    finished = np.zeros(BATCH, bool)
    success, distractor = np.zeros(BATCH, bool), np.zeros(BATCH, bool)
    length = np.zeros(BATCH, int)
    for t in range(40):
        keys = jax.random.split(jax.random.key(t), BATCH)
        _, states, reward, term, trunc, info = vstep(keys, states, act(keys, states), params)
        live = ~finished
        success |= live & np.asarray(info["is_success"])
        distractor |= live & np.asarray(info["touched_distractor"])
        np.testing.assert_allclose(np.asarray(reward)[live], np.asarray(info["is_success"])[live])
        length += live
        finished |= np.asarray(term | trunc)
        if finished.all():
            break
    assert success.mean() >= 0.95
    assert not distractor.any()
    assert length[success].max() < 30


def test_vmapped_worlds_are_independent_and_match_single_steps(reaching, resets, vstep, step):
    env, params = reaching
    states = jax.tree.map(lambda x: x[:BATCH], resets)
    states = states.replace(qpos=jnp.asarray(np.random.default_rng(1).uniform(
        ACTION_LOW, ACTION_HIGH, (BATCH, 3)), jnp.float32))
    actions = jax.random.uniform(jax.random.key(2), (BATCH, 3), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.key(3), BATCH)
    obs, new, reward, *_ = vstep(keys, states, actions, params)
    assert obs.shape == (BATCH, 64, 64, 3) and reward.shape == (BATCH,)
    for b in (0, 13, BATCH - 1):
        one = jax.tree.map(lambda x, b=b: x[b], states)
        s_obs, s_new, s_reward, *_ = step(keys[b], one, actions[b], params)
        np.testing.assert_allclose(s_new.qpos, new.qpos[b], atol=1e-6)
        np.testing.assert_array_equal(s_obs, obs[b])
        assert float(s_reward) == float(reward[b])


# ---------------------------------------------------------------------------- registry/gym
def test_registry_names_and_overrides():
    assert envs.resolve_name("object_reaching") == "ObjectReaching"
    assert envs.resolve_name("object-reaching-bgyr") == "ObjectReachingBGYR"
    env, params = envs.make("ObjectReaching", color_scheme="BGYR", max_steps=125,
                            success_reward=0.04, image_size=32, supersample=1)
    np.testing.assert_allclose(params.target_color, [0.0, 0.0, 1.0])
    assert (int(params.max_steps), float(params.success_reward)) == (125, pytest.approx(0.04))
    assert env.observation_space(params).shape == (32, 32, 3) and env.name == "ObjectReaching"


@pytest.mark.parametrize(
    "overrides,message",
    [({"grid": 3}, r"unknown override 'grid'.*supersample.*color_scheme.*max_steps"),
     ({"max_steps": 0}, r"max_steps=0 must be a positive integer"),
     ({"color_scheme": "RGB"}, r"color_scheme='RGB' is not one of 'VOYC', 'BGYR'"),
     ({"target_color": [1, 0]}, r"target_color=\[1, 0\] must be a finite array of shape \(3\)"),
     ({"distractor_colors": [[2, 0, 0]]},
      r"distractor_colors=.*shape \(k, 3\) with values in \[0.0, 1.0\]"),
     ({"touch_threshold": -0.1}, r"touch_threshold=-0.1 must be a positive number"),
     ({"angle_low": 1.0}, r"angle_low=1.0 must be below angle_high=0.785"),
     ({"supersample": 0}, r"supersample=0 must be an integer of at least 1"),
     ({"image_size": 6.5}, r"image_size=6.5 must be an integer of at least 8")],
)
def test_bad_overrides_are_named(overrides, message):
    with pytest.raises(ValueError, match=message):
        envs.make("ObjectReaching", **overrides)


def test_gymnasium_env_checker_and_action_errors():
    assert {"roca/ObjectReaching-v0", "roca/ObjectReachingBGYR-v0"} <= set(gymnasium.registry)
    env = gymnasium.make("roca/ObjectReaching-v0", max_steps=5).unwrapped
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.uint8 and env.observation_space.contains(obs)
    obs, reward, term, trunc, info = env.step([0.1, -0.2, 0.3])  # a float64 list is fine
    assert set(info) == {"is_success", "touched_distractor"} and isinstance(reward, float)
    for bad in ([0.0, 0.0, 1.5], [0.0, 0.0], [np.nan, 0.0, 0.0], "up", 3):
        with pytest.raises(ValueError, match=r"outside the action space of ObjectReaching: "
                                             r"an array of shape \(3,\) with values in "
                                             r"\[-1.0, 1.0\]"):
            env.step(bad)
    vec = gymnasium.make_vec("roca/ObjectReaching-v0", num_envs=2)  # actions checked first
    with pytest.raises(ValueError, match=r"not 2 actions of ObjectReaching \(expected shape "
                                         r"\(2, 3\)\), each an array of shape \(3,\)"):
        vec.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not 2 actions"):
        vec.step(np.full((2, 3), 2.0))


def test_importing_the_environment_prints_no_warp_notice():
    # MJX prints "Failed to import warp: ..." when its optional Warp backend is missing; the
    # environment runs the JAX backend, so that notice is filtered out of every run's output.
    import subprocess
    import sys
    from pathlib import Path

    done = subprocess.run([sys.executable, "-c", "import envs.object_reaching; print('ok')"],
                          capture_output=True, text=True, check=True,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.stdout == "ok\n"
    assert "Failed to import" not in done.stderr
