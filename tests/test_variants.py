"""Baselines and ablations (issue 7): one compiled gradient step per variant with finite losses,
and each variant's distinguishing mechanism against concrete values.

Sizes are tiny and XLA's backend optimisations are off: compiling dominates on a CPU.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_params import draw_params

import envs
from roca_jax import encoders, mlp_models, ppo, sparse
from roca_jax.losses import (
    Transition,
    actor_loss,
    critic_loss,
    init_params,
    temperature_loss,
    world_model_loss,
)
from roca_jax.networks import MLP, TransitionModel

B, K, D, A = 4, 3, 5, 4
GAMMA = 0.9
LOG_ALPHA = jnp.log(jnp.float32(0.2))
TINY = dict(hidden=8, num_layers=1)
POOLED = dict(TINY, embed_dim=8, head_hidden=8)
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _jit(fn, **kw):
    return jax.jit(fn, compiler_options=FAST_COMPILE, **kw)


def _draw(init_fn, *args, seed=0):
    """Random params from numpy with ``init_fn``'s shapes (Flax's initialisers each compile)."""
    return draw_params(jax.eval_shape(init_fn, *args), seed, noise=0.1)


def _finite(tree):
    """Checked in numpy: an eager jnp op per leaf would compile once per leaf shape."""
    return all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(tree))


def _nonzero(tree):
    return any(np.any(np.asarray(x) != 0) for x in jax.tree.leaves(tree))


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(0)
    return Transition(
        obs=jnp.asarray(rng.normal(size=(B, K, D)), jnp.float32),
        action=jnp.asarray(rng.integers(0, A, size=B), jnp.int32),
        reward=jnp.asarray(rng.normal(size=B), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(B, K, D)), jnp.float32),
        terminated=jnp.asarray([0.0, 1.0, 0.0, 0.0]),
    )


def _direct_q_grads(models, check_loss=False):
    """One compiled step of the three direct-Q SAC losses: ``(losses, grads, expected)``, with
    ``check_loss`` also the discrete critic loss written out action by action."""

    def step(critic, actor, batch, key):
        (lc, _), gc = jax.value_and_grad(mlp_models.direct_critic_loss, has_aux=True)(
            critic, critic, actor, LOG_ALPHA, batch, key, models, GAMMA)
        (la, _), ga = jax.value_and_grad(mlp_models.direct_actor_loss, has_aux=True)(
            actor, critic, LOG_ALPHA, batch, key, models)
        (lt, _), gt = jax.value_and_grad(temperature_loss, has_aux=True)(
            LOG_ALPHA, actor, batch, key, models, 1.0)
        expected = (_expected_discrete_critic_loss(models, critic, actor, batch)
                    if check_loss else jnp.zeros(()))
        return (lc, la, lt), (gc, ga, gt), expected

    return _jit(step)


def _expected_discrete_critic_loss(models, critic, actor, batch):
    """The discrete direct-Q critic loss written out: the exact soft target
    ``sum_a' pi(a'|z') (min_i Q_i(z', a') - alpha log pi(a'|z'))`` (target = online params)."""
    z_next = batch.next_obs
    q_next = jnp.stack([
        jnp.stack([models.critic.apply(jax.tree.map(lambda x, i=i: x[i], critic), z_next,
                                       jax.nn.one_hot(jnp.full(z_next.shape[:1], a), A))
                   for a in range(A)], -1)
        for i in range(2)]).min(axis=0)
    log_pi = jax.nn.log_softmax(models.actor.apply(actor, z_next))
    soft = jnp.sum(jnp.exp(log_pi) * (q_next - jnp.exp(LOG_ALPHA) * log_pi), axis=-1)
    target = batch.reward + GAMMA * (1 - batch.terminated) * soft
    q = jnp.stack([models.critic.apply(jax.tree.map(lambda x, i=i: x[i], critic), batch.obs,
                                       jax.nn.one_hot(batch.action, A)) for i in range(2)])
    return jnp.sum(jnp.mean((q - target) ** 2, -1))


def _q_params(models, obs):
    critic, actor = _draw(lambda o: mlp_models.init_q_params(models, jax.random.key(0), o), obs)
    return critic, actor


# ----------------------------------------------------------------------------- sac_slate
def test_sac_slate_is_invariant_to_slot_order(batch):
    models = mlp_models.make_sac_slate_models(True, A, **TINY)
    critic, actor = _q_params(models, batch.obs)
    perm = jnp.array([2, 0, 1])

    @_jit
    def outputs(critic, actor, z):
        q = mlp_models.double_q_all_actions(models, critic, z)
        return models.actor.apply(actor, z), q

    logits, q = outputs(critic, actor, batch.obs)
    logits_p, q_p = outputs(critic, actor, batch.obs[:, perm])
    np.testing.assert_allclose(logits_p, logits, atol=1e-5)
    np.testing.assert_allclose(q_p, q, atol=1e-5)
    assert q.shape == (2, B, A) and logits.shape == (B, A)
    assert float(jnp.abs(q[0] - q[1]).max()) > 1e-3  # two distinct critics


@pytest.mark.parametrize("variant", ["sac_slate", "sac_gnn_slate"])
def test_direct_q_gradient_step(batch, variant):
    make = {"sac_slate": lambda: mlp_models.make_sac_slate_models(True, A, **TINY),
            "sac_gnn_slate": lambda: mlp_models.make_sac_gnn_slate_models(True, A, **POOLED)}
    models = make[variant]()
    critic, actor = _q_params(models, batch.obs)
    check = variant == "sac_slate"  # the same loss code serves both; check it once
    losses, grads, expected = _direct_q_grads(models, check)(critic, actor, batch,
                                                             jax.random.key(1))
    assert _finite(losses) and _finite(grads)
    assert all(_nonzero(g) for g in grads)
    if check:  # the batched all-action loss equals the loss written out action by action
        np.testing.assert_allclose(losses[0], expected, rtol=1e-5)


def test_direct_q_entropy_backup_zero_is_the_zero_temperature_target(batch):
    """``entropy_backup=0`` drops ``alpha log pi`` from the direct critics' target: the same
    target as a temperature of 0, and with the bonus a different one (alpha 0.2)."""
    models = mlp_models.make_sac_slate_models(True, A, **TINY)
    critic, actor = _q_params(models, batch.obs)

    @_jit
    def targets(critic, actor, batch, key):
        def target(log_alpha, backup):
            return mlp_models.direct_critic_loss(critic, critic, actor, log_alpha, batch, key,
                                                 models, GAMMA, entropy_backup=backup)[1]
        return (target(LOG_ALPHA, 0.0)["target_mean"], target(jnp.float32(-1e4), 1.0)
                ["target_mean"], target(LOG_ALPHA, 1.0)["target_mean"])

    no_bonus, zero_alpha, soft = targets(critic, actor, batch, jax.random.key(1))
    np.testing.assert_allclose(no_bonus, zero_alpha, rtol=1e-6)
    # Three of the four samples bootstrap; each gains gamma * alpha * H(pi) > 0.
    assert float(soft) > float(no_bonus) + 1e-3


def test_sac_slate_continuous_gradient_step(batch):
    models = mlp_models.make_sac_slate_models(False, 2, **TINY)
    critic, actor = _q_params(models, batch.obs)
    cont = batch.replace(action=jnp.tanh(batch.obs[:, 0, :2]))
    losses, grads, _ = _direct_q_grads(models)(critic, actor, cont, jax.random.key(2))
    assert _finite(losses) and _finite(grads) and _nonzero(grads[1])


# -------------------------------------------------------------------------- sac_wm_slate
def test_sac_wm_slate_world_model_critic(batch):
    models = mlp_models.make_sac_wm_slate_models(True, A, **TINY)
    pooled = mlp_models.pool_batch(batch)
    assert pooled.obs.shape == (B, 1, D)
    wm, values, actor = _draw(lambda o: init_params(models, jax.random.key(0), o), pooled.obs)

    @_jit
    def step(wm, values, actor, batch, key):
        (lw, _), gw = jax.value_and_grad(world_model_loss, has_aux=True)(wm, batch, models)
        (lc, _), gc = jax.value_and_grad(critic_loss, has_aux=True)(
            values, values, wm, actor, LOG_ALPHA, batch, key, models, GAMMA)
        (la, _), ga = jax.value_and_grad(actor_loss, has_aux=True)(
            actor, values, wm, LOG_ALPHA, batch, key, models, GAMMA)
        a = jax.nn.one_hot(batch.action, A)
        next_z = models.transition.apply(wm["transition"], batch.obs, a)
        unpooled_next_z = models.transition.apply(wm["transition"], unpooled_obs, a)
        return (lw, lc, la), (gw, gc, ga), next_z, unpooled_next_z

    unpooled_obs = batch.obs
    losses, grads, next_z, unpooled = step(wm, values, actor, pooled, jax.random.key(1))
    assert _finite(losses) and _finite(grads) and all(_nonzero(g) for g in grads)
    assert next_z.shape == (B, 1, D)
    # The transition only sees the mean of the slots: unpooled input, same prediction.
    np.testing.assert_allclose(unpooled, next_z, atol=1e-5)


# ------------------------------------------------------------------------------- sac_cnn
def test_sac_cnn_encoder_and_critic_step():
    encoder = encoders.DQNEncoder(features=16)
    for size, cells in [(50, 2), (64, 4)]:
        frames = jax.ShapeDtypeStruct((2, size, size, 3), jnp.uint8)
        variables = jax.eval_shape(encoder.init, jax.random.key(0), frames)
        assert variables["params"]["dense"]["kernel"].shape == (cells * cells * 64, 16)
    models = mlp_models.make_sac_slate_models(True, A, **TINY)
    rng = np.random.default_rng(1)
    frames = jnp.asarray(rng.integers(0, 256, size=(2, 50, 50, 3)), jnp.uint8)
    critic, actor = _draw(
        lambda f: encoders.init_sac_cnn_params(models, encoder, jax.random.key(0), f), frames)
    pixels = Transition(obs=frames, action=jnp.array([0, 3]), reward=jnp.array([1.0, 0.0]),
                        next_obs=frames[::-1], terminated=jnp.zeros(2))

    @_jit
    def step(critic, actor, batch, key):
        (lc, _), gc = jax.value_and_grad(encoders.sac_cnn_critic_loss, has_aux=True)(
            critic, critic, actor, LOG_ALPHA, batch, key, models, encoder, GAMMA)
        latent = encoders.encode_batch(encoder, critic["encoder"], batch)
        (la, _), ga = jax.value_and_grad(mlp_models.direct_actor_loss, has_aux=True)(
            actor, critic["q"], LOG_ALPHA, latent, key, models)
        return (lc, la), (gc, ga), latent.obs

    losses, (gc, ga), latent_obs = step(critic, actor, pixels, jax.random.key(1))
    assert latent_obs.shape == (2, 1, 16)
    assert _finite(losses) and _finite((gc, ga))
    assert _nonzero(gc["encoder"]) and _nonzero(gc["q"]) and _nonzero(ga)


# ---------------------------------------------------------------------------- roca_cswm
CSWM = encoders.CSWMEncoder(num_slots=K, slot_dim=D, channels=4, mlp_hidden=8)


@pytest.fixture(scope="module")
def cswm_setup():
    from roca_jax.losses import make_models

    models = make_models(True, A, **POOLED)
    rng = np.random.default_rng(2)
    frames = jnp.asarray(rng.integers(0, 256, size=(B, 50, 50, 3)), jnp.uint8)
    wm, stats, values, actor = _draw(
        lambda f: encoders.init_cswm_params(CSWM, models, jax.random.key(0), f), frames)
    stats = jax.tree_util.tree_map_with_path(
        lambda p, x: jnp.ones_like(x) if p[-1].key == "var" else jnp.zeros_like(x), stats)
    pixels = Transition(obs=frames, action=jnp.array([0, 1, 2, 3]),
                        reward=jnp.array([1.0, 0.0, 0.0, -0.1]), next_obs=frames[::-1],
                        terminated=jnp.zeros(B))
    return models, wm, stats, values, actor, pixels


def test_cswm_encoder_shape_and_batch_stats(cswm_setup):
    _, wm, stats, _, _, pixels = cswm_setup

    @_jit
    def both(params, stats, frames):
        train_out, new_stats = encoders.cswm_encode(CSWM, params, stats, frames, train=True)
        return train_out, new_stats, encoders.cswm_encode(CSWM, params, stats, frames)

    slots, new_stats, eval_slots = both(wm["encoder"], stats, pixels.obs)
    assert slots.shape == eval_slots.shape == (B, K, D)
    assert set(new_stats) == {"bn_0", "bn_1", "bn_2"}
    for name in new_stats:
        mean, var = new_stats[name]["mean"], new_stats[name]["var"]
        assert mean.shape == (4,)
        # momentum 0.9: running = 0.9 * old + 0.1 * batch, with old mean 0 and var 1.
        assert float(jnp.abs(mean).max()) > 1e-4
        assert float(jnp.abs(var - 1.0).max()) > 1e-4
    assert float(jnp.abs(slots - eval_slots).max()) > 1e-4  # batch vs running statistics


@_jit
def _hinge_terms(pred, z_next, negatives, near):
    return (encoders.contrastive_hinge_loss(pred, z_next, negatives, margin=0.025),
            encoders.contrastive_hinge_loss(pred, z_next, near, margin=0.025),
            encoders.cswm_energy(near[0], z_next[0], slot_reduce="mean", scale=2.0))


def test_contrastive_hinge_hand_values():
    z_next = np.zeros((2, 2, 3), np.float32)
    far = np.ones((2, 2, 3), np.float32)  # ||far - z'||^2 = 6, far beyond the margin
    near = far.copy()
    near[0] = 0.0
    near[0, 0, 0] = 0.1  # row 1: energy 0.01, hinge 0.025 - 0.01 = 0.015; row 2 far: 0
    (pos, neg), _, _ = _hinge_terms(z_next, z_next, far, near)
    assert float(pos) == 0.0 and float(neg) == 0.0  # equal positives, far negatives
    pred = z_next.copy()
    pred[1, 1, 2] = 0.5  # positive energies 0 and 0.25
    _, (pos, neg), cswm = _hinge_terms(pred, z_next, far, near)
    np.testing.assert_allclose(pos, 0.125, rtol=1e-6)
    np.testing.assert_allclose(neg, 0.0075, rtol=1e-5)
    # C-SWM's own energy: mean over slots times 0.5 / sigma^2 = 2 -> 2 * 0.01 / 2 = 0.01.
    np.testing.assert_allclose(cswm, 0.01, rtol=1e-5)


def test_cswm_world_model_gradient_step(cswm_setup):
    models, wm, stats, values, actor, pixels = cswm_setup

    @_jit
    def step(wm, stats, values, actor, batch, key):
        (lw, (metrics, new_stats)), gw = jax.value_and_grad(
            encoders.cswm_world_model_loss, has_aux=True)(wm, stats, batch, key, CSWM, models)
        # The other losses read detached inference-mode slots (temperature: the cheapest).
        slots = encoders.cswm_slots_batch(CSWM, wm, stats, batch)
        (lt, _), gt = jax.value_and_grad(temperature_loss, has_aux=True)(
            LOG_ALPHA, actor, slots, key, models, 1.0)
        return (lw, lt), (gw, gt), metrics, new_stats

    losses, (gw, gt), metrics, new_stats = step(wm, stats, values, actor, pixels,
                                                jax.random.key(3))
    assert _finite(losses) and _finite((gw, gt)) and _finite(metrics)
    assert _nonzero(gw["encoder"]) and _nonzero(gw["transition"]) and _nonzero(gw["reward"])
    assert _nonzero(gt)
    assert set(metrics) >= {"transition_loss", "reward_loss", "contrastive_loss"}
    assert jax.tree.structure(new_stats) == jax.tree.structure(stats)


# ------------------------------------------------------------------------------- sparse
SPARSE_T = sparse.SparseTransitionModel(**TINY, sparse=sparse.SparseConfig("gnn"))


def _gated_params(params, bias):
    """Sparse-GNN transition params whose interaction weights are ``sigmoid(bias)`` for every
    object (last interaction layer: zero kernel, constant bias)."""
    params = jax.tree.map(lambda x: x, params)  # a copy of the dict structure
    out = params["params"]["gnn"]["interaction"]["gnn"]["node_mlp"]["out"]
    out["kernel"] = np.zeros(out["kernel"].shape, np.float32)
    out["bias"] = np.full(out["bias"].shape, bias, np.float32)
    return params


@_jit
def _gated_outputs(closed, opened, z, a):
    """Sparse transition with all weights 0 and all 1, the node MLP on zero messages and the
    dense ROCA transition with the same GNN params."""
    gnn = closed["params"]["gnn"]["gnn"]
    node_in = jnp.concatenate([z, jnp.broadcast_to(a[:, None], (B, K, A)), jnp.zeros((B, K, 8))],
                              -1)
    no_messages = z + MLP([8], D).apply({"params": gnn["node_mlp"]}, node_in)
    dense = TransitionModel(**TINY).apply({"params": {"gnn": opened["params"]["gnn"]["gnn"]}},
                                          z, a)
    return SPARSE_T.apply(closed, z, a), no_messages, SPARSE_T.apply(opened, z, a), dense


def test_sparse_gnn_weights_gate_the_messages(batch):
    z, a = batch.obs, jax.nn.one_hot(batch.action, A)
    params = _draw(SPARSE_T.init, jax.random.key(0), z, a)
    # w_i = sigmoid(-1e4) = 0 exactly: no messages; w_i = sigmoid(1e4) = 1: the dense model.
    closed, opened = _gated_params(params, -1e4), _gated_params(params, 1e4)
    out, no_messages, out_open, dense = _gated_outputs(closed, opened, z, a)
    np.testing.assert_allclose(out, no_messages, atol=1e-5)
    np.testing.assert_allclose(out_open, dense, atol=1e-5)
    assert float(np.abs(dense - no_messages).max()) > 1e-3


@_jit
def _kl_values():
    zero = jnp.zeros((2, 6))
    at_prior = jnp.full((3,), math.log(0.05 / 0.95))
    return (sparse.srics_kl(zero, 0.05), sparse.srics_kl(zero, 0.05, "sum"),
            sparse.srics_kl(at_prior, 0.05), sparse.bernoulli_kl(jnp.array([-100.0, 100.0])))


def test_srics_kl_hand_value():
    expected = 0.5 * math.log(0.5 / 0.05) + 0.5 * math.log(0.5 / 0.95)
    mean, total, at_prior, saturated = _kl_values()
    np.testing.assert_allclose(mean, expected, rtol=1e-6)
    np.testing.assert_allclose(total, 6 * expected, rtol=1e-6)
    np.testing.assert_allclose(at_prior, 0.0, atol=1e-6)
    assert np.isfinite(np.asarray(saturated)).all()


@_jit
def _edge_samples(logits, key):
    probs = sparse.sample_edges(logits, None, "relaxed")  # no key: the probabilities
    hard = sparse.sample_edges(logits, key, "straight_through")
    grad = jax.grad(lambda x: sparse.sample_edges(x, key, "straight_through").sum())(logits)
    return probs, hard, grad


def test_srics_edge_sampling():
    logits = jnp.array([-3.0, 0.0, 3.0] * 100)
    probs, hard, grad = _edge_samples(logits, jax.random.key(0))
    np.testing.assert_allclose(probs[:3], 1 / (1 + np.exp([3.0, 0.0, -3.0])), rtol=1e-5)
    assert set(np.unique(np.asarray(hard)).tolist()) <= {0.0, 1.0}
    # hard samples average to the Bernoulli parameter; the relaxed gradient flows
    np.testing.assert_allclose(np.asarray(hard).reshape(100, 3).mean(0), probs[:3], atol=0.15)
    assert (np.asarray(grad) > 0).all()


@pytest.mark.parametrize("sparsity", ["gnn", "srics"])
def test_sparse_agent_gradient_step(batch, sparsity):
    models = sparse.make_sparse_models(True, A, sparsity=sparsity, **POOLED,
                                       edge_sample="straight_through")
    wm, values, actor = _draw(lambda o: init_params(models, jax.random.key(0), o), batch.obs)
    srics = sparsity == "srics"
    if srics:
        wm_fn, critic_fn = sparse.srics_world_model_loss, sparse.srics_critic_loss
        actor_fn = sparse.srics_actor_loss
    else:
        wm_fn, critic_fn, actor_fn = world_model_loss, critic_loss, actor_loss

    @_jit
    def step(wm, values, actor, batch, key):
        m = sparse.with_edge_rng(models, key) if srics else models
        (lw, mw), gw = jax.value_and_grad(wm_fn, has_aux=True)(wm, batch, m)
        (lc, mc), gc = jax.value_and_grad(critic_fn, has_aux=True)(
            values, values, wm, actor, LOG_ALPHA, batch, key, m, GAMMA)
        # The actor step is compiled once, with SRICS (the module class is shared).
        (la, ma), ga = jax.value_and_grad(actor_fn, has_aux=True)(
            actor, values, wm, LOG_ALPHA, batch, key, m, GAMMA) if srics else ((lc, {}), gc)
        return (lw, lc, la), (gw, gc, ga), (mw, mc, ma)

    losses, grads, metrics = step(wm, values, actor, batch, jax.random.key(4))
    assert _finite(losses) and _finite(grads) and _finite(metrics)
    gw, gc, ga = grads
    assert _nonzero(gw["transition"]["params"]["gnn"]["interaction"])
    assert _nonzero(gw["reward"]["params"]["net"]["trunk"]["interaction"])
    assert _nonzero(gc["params"]["net"]["trunk"]["interaction"])
    if srics:
        assert _nonzero(ga["params"]["net"]["trunk"]["interaction"])
        assert {"kl_transition", "kl_reward"} <= set(metrics[0])
        assert "kl_value" in metrics[1] and "kl_actor" in metrics[2]
        assert float(metrics[1]["kl_value"]) > 0.0


# ---------------------------------------------------------------------------------- ocrl
def test_gae_hand_computed():
    rewards = jnp.array([[1.0], [0.0], [2.0]])
    values = jnp.array([[0.5], [0.4], [0.3]])
    dones = jnp.array([[0.0], [1.0], [0.0]])
    adv, ret = ppo.gae(rewards, values, dones, jnp.array([0.6]), gamma=0.9, gae_lambda=0.8)
    # t=2: 2 + 0.9 * 0.6 - 0.3 = 2.24; t=1 (episode ends): 0 - 0.4 = -0.4;
    # t=0: (1 + 0.9 * 0.4 - 0.5) + 0.9 * 0.8 * (-0.4) = 0.572.
    np.testing.assert_allclose(adv[:, 0], [0.572, -0.4, 2.24], rtol=1e-5)
    np.testing.assert_allclose(ret[:, 0], [1.072, 0.0, 2.54], rtol=1e-5)


def test_ocrl_pooling_is_invariant_to_slot_order():
    model = ppo.OCRLActorCritic(A, True, d_model=16, num_heads=2, ffn_dim=16, head_hidden=16)
    z = jnp.asarray(np.random.default_rng(3).normal(size=(2, K, D)), jnp.float32)
    params = _draw(model.init, jax.random.key(0), z)
    apply = _jit(model.apply)
    (logits, value), (logits_p, value_p) = apply(params, z), apply(params, z[:, ::-1])
    np.testing.assert_allclose(logits_p, logits, atol=1e-5)
    np.testing.assert_allclose(value_p, value, atol=1e-5)


def test_ocrl_evaluation_plays_unseen_colours_on_object_reaching_only():
    """OCRL's evaluation adds the paper's unseen-colour success on Object Reaching, as the SAC
    trainer's does, with its own key: the greedy and sampled figures stay what they were."""
    from roca_jax import ocrl_cli
    from roca_jax.config import make_config

    def figures(task, unseen_episodes):
        env, params = envs.make(task, max_steps=3)
        config = make_config(task, "quick", algo="ocrl", obs_mode="state", eval_episodes=2,
                             unseen_eval_episodes=unseen_episodes)
        ppo_config = ppo.PPOConfig(num_envs=2, num_steps=4, num_updates=1, update_epochs=1,
                                   minibatch_size=4, d_model=8, num_heads=2, ffn_dim=8,
                                   head_hidden=8)
        encode = ppo.state_encoder(env, params)
        train = ppo.make_ppo_train(env, params, ppo_config, encode)
        init, _ = train.functions()
        weights = init(jax.random.key(0)).params
        evaluate = ocrl_cli.make_evaluate(env, params, config, train.model, encode)
        return {k: float(v) for k, v in _jit(evaluate)(weights, jax.random.key(1)).items()}

    plain, far = figures("ObjectReaching", 0), figures("ObjectReaching", 3)
    assert set(far) - set(plain) == {"eval_return_unseen", "eval_success_unseen"}
    assert {k: far[k] for k in plain} == plain
    assert far["eval_success_unseen"] in (0.0, 1 / 3, 2 / 3, 1.0)  # 3 episodes
    # Navigation has no distractor colours: no unseen figures, whatever the config says.
    assert "eval_success_unseen" not in figures("Navigation5x5", 3)


def test_ocrl_tiny_train_on_state_vectors():
    env, params = envs.make("Navigation5x5", max_steps=6)
    config = ppo.PPOConfig(num_envs=2, num_steps=8, num_updates=2, update_epochs=2,
                           minibatch_size=4, d_model=16, num_heads=2, ffn_dim=16, head_hidden=16)
    train = ppo.make_ppo_train(env, params, config, ppo.state_encoder(env, params))
    runner, metrics = _jit(jax.vmap(train))(jax.random.split(jax.random.key(0), 2))
    assert metrics["loss"].shape == (2, 2)
    assert _finite(metrics)
    assert metrics["episodes"].sum() > 0  # 6-step episodes end within 16 steps
    np.testing.assert_array_equal(metrics["env_steps"], [[16, 32], [16, 32]])
    assert float(metrics["entropy"].min()) > 0.0
    # the two seeds differ, and the parameters moved
    leaf = jax.tree.leaves(runner.params)[0]
    assert float(jnp.abs(leaf[0] - leaf[1]).max()) > 0.0
    with pytest.raises(ValueError, match="multiple of minibatch_size"):
        ppo.make_ppo_train(env, params, config.replace(minibatch_size=5),
                           ppo.state_encoder(env, params))
    # The timed-out episodes' bootstrap values, computed one row per call, are the same
    # (both episodes of the 6-step runs time out together at steps 6 and 12).
    one = ppo.make_ppo_train(env, params, config.replace(timeout_encode_rows=1),
                             ppo.state_encoder(env, params))
    _, again = _jit(jax.vmap(one))(jax.random.split(jax.random.key(0), 2))
    np.testing.assert_allclose(again["loss"], metrics["loss"], rtol=1e-5)
    plain = ppo.make_ppo_train(env, params, config.replace(bootstrap_truncation=False),
                               ppo.state_encoder(env, params))
    _, unbootstrapped = _jit(jax.vmap(plain))(jax.random.split(jax.random.key(0), 2))
    assert not np.allclose(unbootstrapped["loss"], metrics["loss"], rtol=1e-3)
    with pytest.raises(ValueError, match="timeout_encode_rows=0 must be at least 1"):
        config.replace(timeout_encode_rows=0).validate()
