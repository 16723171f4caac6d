"""ROCA losses against hand-worked values, gradient routing and the two critic arrangements.

Closed-form cases zero the kernel of each model's last Dense layer, so that R, V, dz and the
logits are the known biases whatever the slots are.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_params import constant_output, draw_params

from roca_jax.losses import (
    Transition,
    actor_loss,
    critic_loss,
    double_q_values,
    init_params,
    make_models,
    q_values,
    temperature_loss,
    world_model_errors,
    world_model_loss,
)
from roca_jax.networks import sample_tanh_gaussian

B, K, D, A = 4, 3, 3, 4
SIZES = dict(hidden=8, num_layers=1, embed_dim=8, head_hidden=8)
DISCRETE = make_models(True, A, **SIZES)
CONTINUOUS = make_models(False, 2, **SIZES)
GAMMA = 0.9
STATIC = ("models", "shared_world_model")


# Compiling dominates these tests on a CPU: each loss and arrangement is compiled once, for
# both the value and the gradient checks, and with XLA's backend optimisations off, which
# halves compile time and leaves the maths under test unchanged.
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _jit(fn, static=()):
    return jax.jit(fn, static_argnames=static, compiler_options=FAST_COMPILE)


def _value_and_grad(loss, argnums, static):
    """Jitted ``((loss, metrics), grads)``."""
    return _jit(jax.value_and_grad(loss, argnums=argnums, has_aux=True), static)


wm_vg = _value_and_grad(world_model_loss, 0, STATIC)
critic_vg = _value_and_grad(critic_loss, (0, 1, 2, 3, 4), STATIC)
actor_vg = _value_and_grad(actor_loss, (0, 1, 2, 3), STATIC)
temperature_vg = _value_and_grad(temperature_loss, 0, ("models",))
q_fn = _jit(q_values, ("models",))
discrete_log_pi = _jit(lambda actor, z: jax.nn.log_softmax(DISCRETE.actor.apply(actor, z)))


def _log(x):
    return jnp.log(jnp.float32(x))


# Wrappers that always pass the same argument kinds, so that jit's cache is hit across tests.
def _wm(wm, batch, models, shared=True, beta_t=1.0, beta_r=1.0):
    return wm_vg(wm, batch, models=models, beta_t=beta_t, beta_r=beta_r, shared_world_model=shared)


def _critic(models, value, target_value, wm, actor, alpha, batch, key, shared=True, target_wm=None,
            backup=1.0):
    return critic_vg(
        value,
        target_value,
        wm,
        actor,
        _log(alpha),
        batch,
        key,
        models=models,
        gamma=GAMMA,
        shared_world_model=shared,
        target_wm_params=target_wm,
        entropy_backup=jnp.float32(backup),  # always an array: one compiled critic
    )


def _actor(models, actor, value, wm, alpha, batch, key, shared=True):
    return actor_vg(
        actor,
        value,
        wm,
        _log(alpha),
        batch,
        key,
        models=models,
        gamma=GAMMA,
        shared_world_model=shared,
    )


def _temperature(models, alpha, actor, batch, key, target_entropy):
    return temperature_vg(
        _log(alpha), actor, batch, key, models=models, target_entropy=target_entropy
    )


def _random_params(models, obs, shared_world_model=True, seed=0):
    """``(wm, value, target_value, actor)`` params drawn with numpy into the layout of
    ``init_params`` (Flax's own initialisers would each compile on this CPU)."""
    shapes = jax.eval_shape(
        lambda k: init_params(models, k, obs, shared_world_model), jax.random.key(0)
    )
    wm, value, actor = draw_params(shapes, seed, noise=0.3)
    target_value = draw_params(shapes[1], seed + 1, noise=0.3)
    return wm, value, target_value, actor


def _batch(models, seed=0, terminated=(0.0, 1.0, 0.0, 0.0)):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(B, K, D))
    if models.discrete:
        action = jnp.asarray(rng.integers(0, models.action_size, size=B), jnp.int32)
    else:
        action = jnp.asarray(rng.uniform(-1, 1, size=(B, models.action_size)), jnp.float32)
    return Transition(
        obs=jnp.asarray(obs, jnp.float32),
        action=action,
        reward=jnp.asarray([1.0, 0.0, -1.0, 0.5]),
        next_obs=jnp.asarray(obs + rng.normal(size=obs.shape), jnp.float32),
        terminated=jnp.asarray(terminated, jnp.float32),
    )


TRANSITION_OUT = ("params", "gnn", "node_mlp", "out")
HEAD_OUT = ("params", "head", "out")

# Constants of the closed-form discrete cases.
DELTA = [0.1, -0.2, 0.3]
R0 = 0.5
VALUES = [[1.0], [2.0]]  # the two critics' V
TARGET_VALUES = [[4.0], [3.0]]  # min picks the second target critic
PI = np.array([0.4, 0.3, 0.2, 0.1])
ENTROPY = -float(np.sum(PI * np.log(PI)))  # 1.2798542258336674
ALPHA = 0.5


@pytest.fixture(scope="module")
def constant_discrete():
    batch = _batch(DISCRETE)
    wm, value, target_value, actor = _random_params(DISCRETE, batch.obs)
    wm = {
        "transition": constant_output(wm["transition"], TRANSITION_OUT, DELTA),
        "reward": constant_output(wm["reward"], HEAD_OUT, [R0]),
    }
    value = constant_output(value, HEAD_OUT, VALUES)
    target_value = constant_output(target_value, HEAD_OUT, TARGET_VALUES)
    actor = constant_output(actor, HEAD_OUT, np.log(PI))
    return batch, wm, value, target_value, actor


def test_init_params_layout():
    obs = jnp.zeros((B, K, D))
    for shared in (True, False):
        wm, value, actor = jax.eval_shape(
            lambda k, shared=shared: init_params(DISCRETE, k, obs, shared), jax.random.key(0)
        )
        assert sorted(wm) == ["reward", "transition"]
        kernel = wm["transition"]["params"]["gnn"]["edge_in"]["kernel"].shape
        assert kernel == ((2 * D + A, 8) if shared else (2, 2 * D + A, 8))
        assert value["params"]["head"]["out"]["bias"].shape == (2, 1)
        assert actor["params"]["head"]["out"]["bias"].shape == (A,)


def test_world_model_loss_closed_form(constant_discrete):
    batch, wm, *_ = constant_discrete
    batch = batch.replace(next_obs=batch.obs + jnp.array([0.0, 0.0, 0.5]))
    (loss, metrics), _ = _wm(wm, batch, DISCRETE, beta_t=2.0, beta_r=0.5)
    # Each slot is off by (0.1, -0.2, -0.2): 0.09 per slot, summed over K = 3 slots.
    np.testing.assert_allclose(metrics["transition_loss"], 0.27, rtol=1e-5)
    # Predicting no change misses (0, 0, 0.5) per slot: 0.25 per slot, 0.75 over K = 3.
    np.testing.assert_allclose(metrics["transition_copy_loss"], 0.75, rtol=1e-6)
    # R = 0.5 against rewards (1, 0, -1, 0.5): (0.25 + 0.25 + 2.25 + 0) / 4.
    np.testing.assert_allclose(metrics["reward_loss"], 0.6875, rtol=1e-6)
    np.testing.assert_allclose(loss, 2.0 * 0.27 + 0.5 * 0.6875, rtol=1e-5)


def test_world_model_errors_are_the_losses_per_sample(constant_discrete):
    """The same closed form as above, sample by sample; their means are the loss's metrics,
    and stacked copies of one model double each, as the loss's metrics do."""
    batch, wm, *_ = constant_discrete
    shift = jnp.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    batch = batch.replace(next_obs=batch.obs + shift[:, None, :])
    errors_fn = _jit(world_model_errors, STATIC)

    def errors_of(params, shared=True):
        return errors_fn(models=DISCRETE, wm_params=params, z=batch.obs,
                         action_vec=jax.nn.one_hot(batch.action, A), reward=batch.reward,
                         next_z=batch.next_obs, shared_world_model=shared)

    errors = errors_of(wm)
    # dz = (0.1, -0.2, 0.3) per slot against the shifts: per slot 0.09, 0.09, 0.14 and 0.94
    # (0.81 + 0.04 + 0.09), times K = 3 slots.
    np.testing.assert_allclose(errors["transition"], [0.27, 0.27, 0.42, 2.82], rtol=1e-5)
    np.testing.assert_allclose(errors["transition_copy"], [0.75, 0.75, 0.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(errors["reward"], [0.25, 0.25, 2.25, 0.0], rtol=1e-6)
    (_, metrics), _ = _wm(wm, batch, DISCRETE)
    for name in ("transition", "reward", "transition_copy"):
        np.testing.assert_allclose(np.mean(errors[name]), metrics[f"{name}_loss"], rtol=1e-5)
    stacked = jax.tree_util.tree_map(lambda x: np.stack([x, x]), wm)
    doubled = errors_of(stacked, shared=False)
    for name, value in errors.items():
        np.testing.assert_allclose(doubled[name], 2.0 * value, rtol=1e-5)


def test_critic_loss_closed_form(constant_discrete):
    batch, wm, value, target_value, actor = constant_discrete
    (loss, metrics), _ = _critic(
        DISCRETE, value, target_value, wm, actor, ALPHA, batch, jax.random.key(0)
    )
    # Q_targ = 0.5 + 0.9 * min(4, 3) = 3.2 for every action; soft value 3.2 + alpha * H.
    soft = 3.2 + ALPHA * ENTROPY
    target = np.array([1.0 + GAMMA * soft, 0.0, -1.0 + GAMMA * soft, 0.5 + GAMMA * soft])
    np.testing.assert_allclose(metrics["target_mean"], target.mean(), rtol=1e-5)
    np.testing.assert_allclose(metrics["target_mean"], 2.7169508012188626, rtol=1e-5)
    # Q_1 = 0.5 + 0.9 * 1 = 1.4 and Q_2 = 0.5 + 0.9 * 2 = 2.3.
    np.testing.assert_allclose(metrics["q1_mean"], 1.4, rtol=1e-5)
    np.testing.assert_allclose(metrics["q2_mean"], 2.3, rtol=1e-5)
    expected = np.mean((1.4 - target) ** 2) + np.mean((2.3 - target) ** 2)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    np.testing.assert_allclose(loss, 7.91275515429727, rtol=1e-5)
    np.testing.assert_allclose(metrics["critic_loss"], loss)


@pytest.mark.parametrize("backup", [0.0, 0.5])
def test_entropy_backup_scales_the_targets_entropy_term(constant_discrete, backup):
    batch, wm, value, target_value, actor = constant_discrete
    (loss, metrics), _ = _critic(
        DISCRETE, value, target_value, wm, actor, ALPHA, batch, jax.random.key(0), backup=backup
    )
    # As in the closed form above, with the entropy bonus alpha H weighted by ``backup``:
    # 3.2 alone without it (the rewards-only backup), 3.2 + 0.5 * 0.5 * 1.27985 at half;
    # the mean target is (0.5 + 3 * 0.9 * soft) / 4.
    soft = 3.2 + backup * ALPHA * ENTROPY
    target = np.array([1.0 + GAMMA * soft, 0.0, -1.0 + GAMMA * soft, 0.5 + GAMMA * soft])
    want_mean = {0.0: 2.285, 0.5: 2.5009754006094314}[backup]
    np.testing.assert_allclose(target.mean(), want_mean, rtol=1e-6)
    np.testing.assert_allclose(metrics["target_mean"], want_mean, rtol=1e-5)
    expected = np.mean((1.4 - target) ** 2) + np.mean((2.3 - target) ** 2)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    # The online critics' Q does not depend on the backup.
    np.testing.assert_allclose(metrics["q1_mean"], 1.4, rtol=1e-5)


def test_actor_loss_closed_form(constant_discrete):
    batch, wm, value, _, actor = constant_discrete
    (loss, metrics), _ = _actor(DISCRETE, actor, value, wm, ALPHA, batch, jax.random.key(0))
    # sum_a pi (alpha log pi - min(1.4, 2.3)) = -alpha H - 1.4.
    np.testing.assert_allclose(loss, -ALPHA * ENTROPY - 1.4, rtol=1e-5)
    np.testing.assert_allclose(loss, -2.0399271129168337, rtol=1e-5)
    np.testing.assert_allclose(metrics["entropy"], ENTROPY, rtol=1e-5)


def test_discrete_temperature_loss_closed_form(constant_discrete):
    batch, *_, actor = constant_discrete
    (loss, metrics), grad = _temperature(
        DISCRETE, ALPHA, actor, batch, jax.random.key(0), 0.6 * math.log(A)
    )
    # alpha (H - H_target) = 0.5 * (1.27985 - 0.6 log 4).
    np.testing.assert_allclose(loss, 0.2240388045808665, rtol=1e-5)
    np.testing.assert_allclose(metrics["alpha"], ALPHA, rtol=1e-6)
    np.testing.assert_allclose(metrics["entropy"], ENTROPY, rtol=1e-5)
    # d/dlog_alpha of alpha (H - H_target) is the loss itself: positive, so alpha falls.
    np.testing.assert_allclose(grad, 0.2240388045808665, rtol=1e-5)


def test_continuous_temperature_loss_uses_the_sampled_log_prob():
    batch = _batch(CONTINUOUS)
    *_, actor = _random_params(CONTINUOUS, batch.obs)
    mean, log_std = jnp.array([0.2, -0.1]), jnp.array([-0.5, -1.0])
    actor = constant_output(actor, ("params", "mean_head", "out"), mean)
    actor = constant_output(actor, ("params", "log_std_head", "out"), log_std)
    key = jax.random.key(11)
    (loss, metrics), grad = _temperature(CONTINUOUS, 0.2, actor, batch, key, -3.0)
    _, log_prob = sample_tanh_gaussian(
        jnp.broadcast_to(mean, (B, 2)), jnp.broadcast_to(log_std, (B, 2)), key
    )
    expected = -0.2 * np.mean(np.asarray(log_prob) - 3.0)  # -alpha (log pi + H_target)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    np.testing.assert_allclose(metrics["entropy"], -np.mean(log_prob), rtol=1e-5)
    np.testing.assert_allclose(grad, expected, rtol=1e-5)


# Host-side (numpy) tree helpers: an eager jnp op per leaf shape would compile each time.
def _per_critic(params, i):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], params)


@pytest.mark.parametrize("terminated", [(0.0, 1.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0)])
def test_discrete_target_sums_over_every_action(terminated):
    batch = _batch(DISCRETE, seed=1, terminated=terminated)
    wm, value, target_value, actor = _random_params(DISCRETE, batch.obs, seed=1)
    alpha = 0.3
    (loss, metrics), _ = _critic(
        DISCRETE, value, target_value, wm, actor, alpha, batch, jax.random.key(0)
    )

    # Reference: the critics one action at a time, then the sums in numpy.
    q_targ = np.array(
        [
            [
                q_fn(
                    DISCRETE,
                    wm,
                    _per_critic(target_value, i),
                    batch.next_obs,
                    jax.nn.one_hot(jnp.full((B,), a), A),
                    GAMMA,
                )
                for a in range(A)
            ]
            for i in range(2)
        ]
    )  # [2, A, B]
    assert np.abs(q_targ[:, 0] - q_targ[:, 1]).max() > 1e-3  # actions really differ
    log_pi = np.asarray(discrete_log_pi(actor, batch.next_obs))
    soft = np.sum(np.exp(log_pi) * (q_targ.min(axis=0).T - alpha * log_pi), axis=-1)
    target = np.asarray(batch.reward) + GAMMA * (1.0 - np.asarray(terminated)) * soft
    if all(terminated):
        np.testing.assert_array_equal(target, batch.reward)  # no bootstrap at all
    q = np.array(
        [
            q_fn(
                DISCRETE,
                wm,
                _per_critic(value, i),
                batch.obs,
                jax.nn.one_hot(batch.action, A),
                GAMMA,
            )
            for i in range(2)
        ]
    )
    np.testing.assert_allclose(metrics["target_mean"], target.mean(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(loss, np.sum(np.mean((q - target) ** 2, axis=-1)), rtol=1e-5)


def _is_zero(tree):
    return all(np.abs(np.asarray(x)).max() == 0.0 for x in jax.tree_util.tree_leaves(tree))


@pytest.mark.parametrize("models,shared", [(DISCRETE, True), (DISCRETE, False), (CONTINUOUS, True)])
def test_critic_loss_trains_only_the_value_models(models, shared):
    batch = _batch(models, seed=2)
    wm, value, target_value, actor = _random_params(models, batch.obs, shared, seed=2)
    target_wm = None if shared else jax.tree_util.tree_map(lambda x: np.asarray(x) + 0.01, wm)
    _, grads = _critic(
        models, value, target_value, wm, actor, 0.2, batch, jax.random.key(3), shared, target_wm
    )
    value_grad, target_grad, wm_grad, actor_grad, alpha_grad = grads
    assert all(_is_zero(g) for g in (target_grad, wm_grad, actor_grad, alpha_grad))
    for i in range(2):  # both critics learn
        assert not _is_zero(_per_critic(value_grad, i))


@pytest.mark.parametrize("models", [DISCRETE, CONTINUOUS])
def test_actor_loss_trains_only_the_actor(models):
    batch = _batch(models, seed=4)
    wm, value, _, actor = _random_params(models, batch.obs, seed=4)
    # With alpha = 0 only -min Q remains; for the continuous actor its gradient can reach the
    # actor only through the sampled action, via R, dz and V.
    (_, metrics), grads = _actor(models, actor, value, wm, 0.0, batch, jax.random.key(5))
    actor_grad, value_grad, wm_grad, alpha_grad = grads
    assert not _is_zero(actor_grad)
    assert all(_is_zero(g) for g in (value_grad, wm_grad, alpha_grad))
    assert np.isfinite(float(metrics["entropy"]))


def test_world_model_loss_trains_transition_and_reward():
    batch = _batch(DISCRETE, seed=6)
    wm, *_ = _random_params(DISCRETE, batch.obs, seed=6)
    _, grads = _wm(wm, batch, DISCRETE)
    assert not _is_zero(grads["transition"]) and not _is_zero(grads["reward"])
    # Each term trains only its own model.
    _, reward_only = _wm(wm, batch, DISCRETE, beta_t=0.0)
    assert _is_zero(reward_only["transition"]) and not _is_zero(reward_only["reward"])
    _, transition_only = _wm(wm, batch, DISCRETE, beta_r=0.0)
    assert not _is_zero(transition_only["transition"]) and _is_zero(transition_only["reward"])


def test_prototype_with_identical_world_models_matches_shared():
    batch = _batch(DISCRETE, seed=7)
    wm, value, target_value, actor = _random_params(DISCRETE, batch.obs, seed=7)
    stacked = jax.tree_util.tree_map(lambda x: np.stack([x, x]), wm)
    key = jax.random.key(8)

    q_shape = jax.eval_shape(
        lambda: double_q_values(
            DISCRETE,
            stacked,
            value,
            batch.obs,
            jax.nn.one_hot(batch.action, A),
            GAMMA,
            shared_world_model=False,
        )
    ).shape
    assert q_shape == (2, B)

    (shared, shared_metrics), _ = _critic(DISCRETE, value, target_value, wm, actor, 0.2, batch, key)
    (proto, proto_metrics), proto_grads = _critic(
        DISCRETE, value, target_value, stacked, actor, 0.2, batch, key, False, stacked
    )
    np.testing.assert_allclose(proto, shared, rtol=1e-5)
    for name in ("q1_mean", "q2_mean", "target_mean"):
        np.testing.assert_allclose(proto_metrics[name], shared_metrics[name], rtol=1e-5)
    assert jax.tree_util.tree_structure(proto_grads[2]) == jax.tree_util.tree_structure(stacked)

    (shared, _), _ = _actor(DISCRETE, actor, value, wm, 0.2, batch, key)
    (proto, _), _ = _actor(DISCRETE, actor, value, stacked, 0.2, batch, key, False)
    np.testing.assert_allclose(proto, shared, rtol=1e-5)

    (shared, shared_metrics), _ = _wm(wm, batch, DISCRETE)
    (proto, proto_metrics), proto_grads = _wm(stacked, batch, DISCRETE, False)
    np.testing.assert_allclose(proto, 2.0 * shared, rtol=1e-5)
    for name in ("reward_loss", "transition_copy_loss"):
        np.testing.assert_allclose(proto_metrics[name], 2.0 * shared_metrics[name], rtol=1e-5)
    # Each stacked world model gets the gradient of its own loss, equal to the shared one's.
    _, shared_grads = _wm(wm, batch, DISCRETE)
    for i in range(2):
        for got, want in zip(
            jax.tree_util.tree_leaves(_per_critic(proto_grads, i)),
            jax.tree_util.tree_leaves(shared_grads),
            strict=True,
        ):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)

    with pytest.raises(ValueError, match="target_wm_params"):
        critic_loss(
            value,
            target_value,
            stacked,
            actor,
            _log(0.2),
            batch,
            key,
            DISCRETE,
            GAMMA,
            shared_world_model=False,
        )


def test_continuous_losses_are_finite_and_terminal_targets_do_not_bootstrap():
    batch = _batch(CONTINUOUS, seed=9, terminated=(1.0, 1.0, 1.0, 1.0))
    wm, value, target_value, actor = _random_params(CONTINUOUS, batch.obs, seed=9)
    key = jax.random.key(10)

    (loss, metrics), _ = _critic(CONTINUOUS, value, target_value, wm, actor, 0.2, batch, key)
    assert np.isfinite(float(loss))
    np.testing.assert_allclose(metrics["target_mean"], np.mean(batch.reward), rtol=1e-6)

    (loss, metrics), _ = _actor(CONTINUOUS, actor, value, wm, 0.2, batch, key)
    assert np.isfinite(float(loss)) and np.isfinite(float(metrics["entropy"]))

    (loss, metrics), _ = _wm(wm, batch, CONTINUOUS)
    assert np.isfinite(float(loss)) and float(metrics["transition_loss"]) > 0
