"""The continue predictor of the paper's appendix (``continue_model=True``): its place in the
world model's params, Q = R + gamma c V(z + dz) and its cross-entropy against hand-worked
values, gradient routing, and one compiled trainer update.

Closed-form cases zero the kernel of each model's last Dense layer, so that R, V, dz and the
continue logit are the known biases whatever the slots are (as in tests/test_losses.py).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_params import constant_output, draw_params

import envs
from roca_jax.config import make_config
from roca_jax.losses import (
    Transition,
    binary_cross_entropy,
    critic_loss,
    double_q_values,
    init_params,
    make_models,
    q_values,
    world_model_loss,
)
from roca_jax.trainer import make_train

B, K, D, A = 4, 3, 3, 4
SIZES = dict(hidden=8, num_layers=1, embed_dim=8, head_hidden=8)
PLAIN = make_models(True, A, **SIZES)
WITH_C = make_models(True, A, continue_model=True, **SIZES)
GAMMA = 0.9
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
HEAD_OUT = ("params", "head", "out")
TRANSITION_OUT = ("params", "gnn", "node_mlp", "out")
LOGIT = math.log(3.0)  # c = sigmoid(log 3) = 0.75


def _jit(fn, static=()):
    return jax.jit(fn, static_argnames=static, compiler_options=FAST_COMPILE)


def _batch(terminated=(0.0, 1.0, 0.0, 0.0)):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(B, K, D))
    return Transition(
        obs=jnp.asarray(obs, jnp.float32),
        action=jnp.asarray(rng.integers(0, A, size=B), jnp.int32),
        reward=jnp.asarray([1.0, 0.0, -1.0, 0.5]),
        next_obs=jnp.asarray(obs, jnp.float32),
        terminated=jnp.asarray(terminated, jnp.float32),
    )


@pytest.fixture(scope="module")
def constant():
    """``(batch, wm, value)``: R = 0.5, dz = 0, continue logit log 3, V = (1, 2)."""
    batch = _batch()
    shapes = jax.eval_shape(lambda k: init_params(WITH_C, k, batch.obs), jax.random.key(0))
    wm, value, _ = draw_params(shapes, 0, noise=0.3)
    wm = {"transition": constant_output(wm["transition"], TRANSITION_OUT, [0.0, 0.0, 0.0]),
          "reward": constant_output(wm["reward"], HEAD_OUT, [0.5]),
          "continue": constant_output(wm["continue"], HEAD_OUT, [LOGIT])}
    return batch, wm, constant_output(value, HEAD_OUT, [[1.0], [2.0]])


def test_continue_params_join_the_world_model_and_leave_the_others_as_they_were():
    obs = jnp.zeros((B, K, D))
    init = _jit(init_params, ("models", "shared_world_model"))
    key = jax.random.key(3)
    plain_wm, plain_values, plain_actor = init(PLAIN, key, obs)
    wm, values, actor = init(WITH_C, key, obs)
    assert sorted(wm) == ["continue", "reward", "transition"]
    assert sorted(plain_wm) == ["reward", "transition"]
    # The continue predictor draws from a key of its own: every other network is unchanged,
    # so a run with and without it starts from the same transition, reward, value and actor.
    same = jax.tree.map(np.array_equal,
                        (plain_wm, plain_values, plain_actor),
                        ({k: wm[k] for k in plain_wm}, values, actor))
    assert all(jax.tree.leaves(same))
    # Its shapes are the reward model's; its values are not.
    assert jax.tree.map(np.shape, wm["continue"]) == jax.tree.map(np.shape, wm["reward"])
    assert not np.array_equal(wm["continue"]["params"]["trunk"]["gnn"]["edge_in"]["kernel"],
                              wm["reward"]["params"]["trunk"]["gnn"]["edge_in"]["kernel"])
    # Stacked world models (one per critic) stack the continue predictor too.
    stacked, _, _ = jax.eval_shape(lambda k: init_params(WITH_C, k, obs, False), key)
    assert stacked["continue"]["params"]["head"]["out"]["bias"].shape == (2, 1)


def test_q_is_reward_plus_gamma_c_value(constant):
    batch, wm, value = constant
    a = jax.nn.one_hot(batch.action, A)
    q1 = _jit(q_values, ("models",))(WITH_C, wm, jax.tree.map(lambda x: x[0], value),
                                     batch.obs, a, GAMMA)
    # 0.5 + 0.9 * 0.75 * 1 = 1.175 for every sample, whatever the slots.
    np.testing.assert_allclose(q1, np.full(B, 1.175), rtol=1e-6)
    both = _jit(double_q_values, ("models", "shared_world_model"))(
        WITH_C, wm, value, batch.obs, a, GAMMA)
    # The second critic's V = 2: 0.5 + 0.9 * 0.75 * 2 = 1.85.
    np.testing.assert_allclose(both, [[1.175] * B, [1.85] * B], rtol=1e-6)
    # Without the continue predictor the same params give eq. 9: 0.5 + 0.9 * V.
    plain = {k: wm[k] for k in ("transition", "reward")}
    np.testing.assert_allclose(
        _jit(double_q_values, ("models", "shared_world_model"))(
            PLAIN, plain, value, batch.obs, a, GAMMA),
        [[1.4] * B, [2.3] * B], rtol=1e-6)


def test_binary_cross_entropy_hand_values():
    logits = jnp.array([LOGIT, LOGIT, 0.0, -100.0, 100.0])
    labels = jnp.array([1.0, 0.0, 1.0, 0.0, 0.0])
    expected = [-math.log(0.75), -math.log(0.25), math.log(2.0), 0.0, 100.0]
    np.testing.assert_allclose(_jit(binary_cross_entropy)(logits, labels), expected,
                               rtol=1e-6, atol=1e-6)


def test_world_model_loss_adds_the_weighted_cross_entropy(constant):
    batch, wm, _ = constant
    vg = _jit(jax.value_and_grad(world_model_loss, has_aux=True),
              ("models", "shared_world_model"))
    (loss, metrics), grads = vg(wm, batch, models=WITH_C, beta_t=1.0, beta_r=1.0,
                                beta_c=jnp.float32(2.0))
    # Labels 1 - d = (1, 0, 1, 1) against c = 0.75: three of -log 0.75, one of -log 0.25.
    bce = (3 * -math.log(0.75) - math.log(0.25)) / 4
    np.testing.assert_allclose(metrics["continue_loss"], bce, rtol=1e-6)
    np.testing.assert_allclose(bce, 0.5623351446188083, rtol=1e-12)
    # dz = 0 and next_obs = obs: no transition error; R = 0.5 against (1, 0, -1, 0.5).
    np.testing.assert_allclose(metrics["transition_loss"], 0.0, atol=1e-12)
    np.testing.assert_allclose(metrics["reward_loss"], 0.6875, rtol=1e-6)
    np.testing.assert_allclose(loss, 0.6875 + 2.0 * bce, rtol=1e-6)
    # d/dlogit of the mean BCE is mean(c - y) = (0.75 - 1) * 3/4 + 0.75 / 4 = 0.0: the
    # bias of a constant logit of log 3 sits at the optimum for one termination in four.
    np.testing.assert_allclose(grads["continue"]["params"]["head"]["out"]["bias"], [0.0],
                               atol=1e-6)
    # One termination in two moves it: mean(c - y) = 0.75 - 0.5, times beta_c = 2.
    (_, _), grads = vg(wm, batch.replace(terminated=jnp.array([0.0, 1.0, 0.0, 1.0])),
                       models=WITH_C, beta_t=1.0, beta_r=1.0, beta_c=jnp.float32(2.0))
    np.testing.assert_allclose(grads["continue"]["params"]["head"]["out"]["bias"], [0.5],
                               rtol=1e-5)


def test_the_critic_loss_does_not_train_the_continue_predictor(constant):
    batch, wm, value = constant
    shapes = jax.eval_shape(lambda k: init_params(WITH_C, k, batch.obs), jax.random.key(0))
    actor = draw_params(shapes[2], 1, noise=0.3)
    grads = _jit(jax.grad(critic_loss, argnums=(0, 2), has_aux=True),
                 ("models", "shared_world_model"))(
        value, value, wm, actor, jnp.log(jnp.float32(0.5)), batch, jax.random.key(0),
        models=WITH_C, gamma=GAMMA)
    (value_grads, wm_grads), _ = grads
    assert all(np.all(np.asarray(g) == 0) for g in jax.tree.leaves(wm_grads))
    assert any(np.any(np.asarray(g) != 0) for g in jax.tree.leaves(value_grads))


def test_trainer_update_trains_the_continue_predictor():
    config = make_config("navigation3x3", "quick", obs_mode="state", continue_model=True,
                         num_envs=2, prefill_steps=8, buffer_size=16, batch_size=4,
                         total_steps=32, eval_every=8, eval_episodes=1, hidden=8,
                         num_layers=1, embed_dim=8, head_hidden=8, updates_per_step=1)
    trainer = make_train(config, env=envs.make("Navigation3x3", max_steps=3))
    key = jax.random.key(0)
    ts = jax.jit(trainer.init_train_state)(key, trainer.config)
    assert "continue" in ts.wm
    shape = (2, trainer.num_slots, trainer.slot_dim)
    example = trainer.example_transition(jnp.zeros(shape))
    buffer = trainer.buffer.init(example)
    for i in range(4):
        ks = jax.random.split(jax.random.fold_in(key, i), 3)
        buffer = trainer.buffer.add(buffer, example.replace(
            obs=jax.random.normal(ks[0], shape), next_obs=jax.random.normal(ks[1], shape),
            action=jax.random.randint(ks[2], (2,), 0, trainer.models.action_size),
            reward=jnp.array([1.0, 0.0]), terminated=jnp.array([1.0, 0.0])))
    new, metrics = jax.jit(trainer.update)(ts, buffer, key, trainer.config)
    assert np.isfinite(float(metrics["continue_loss"]))
    # Half the buffer terminated and the logit starts near 0: the cross-entropy is near log 2.
    assert 0.3 < float(metrics["continue_loss"]) < 1.2
    moved = jax.tree.map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))),
                         ts.wm["continue"], new.wm["continue"])
    assert any(jax.tree.leaves(moved))


@pytest.mark.parametrize("algo", ["sac_gnn_slate", "roca_sparse_gnn"])
def test_continue_model_is_refused_where_there_is_no_gnn_world_model(algo):
    with pytest.raises(ValueError, match=rf"continue_model=True .*algo='{algo}'"):
        make_config("navigation3x3", "quick", obs_mode="state", algo=algo,
                    continue_model=True).validate()
