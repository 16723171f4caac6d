"""Graph networks: slot symmetry, no self-messages, the factored edge layer, action routing,
the tanh-Gaussian density and the bf16 option."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy_params import draw_params

from roca_jax.networks import (
    GNN,
    LOG_STD_MAX,
    LOG_STD_MIN,
    MLP,
    ContinuousActor,
    DiscreteActor,
    PairwiseDense,
    RewardModel,
    TransitionModel,
    ValueModel,
    deterministic_action,
    offdiagonal,
    offdiagonal_pairs,
    sample_tanh_gaussian,
)

B, K, D, A = 3, 4, 5, 6
SMALL = dict(hidden=16, num_layers=1)
POOLED = dict(SMALL, embed_dim=8, head_hidden=8)


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    z = jnp.asarray(rng.normal(size=(B, K, D)), jnp.float32)
    action = jnp.asarray(np.eye(A)[rng.integers(0, A, size=B)], jnp.float32)
    return z, action


def _init(model, *args, seed=0):
    """Random parameters without running Flax's initialisers, whose many small random ops
    each compile on a CPU: shapes from ``eval_shape``, values from numpy."""
    return draw_params(jax.eval_shape(model.init, jax.random.key(0), *args), seed, noise=0.1)


def _apply(model, method=None):
    """Jitted ``model.apply``; XLA's backend optimisations are off because compiling, not
    running, dominates these tests on a CPU."""
    return jax.jit(
        lambda params, *args: model.apply(params, *args, method=method),
        compiler_options={
            "xla_backend_optimization_level": 0,
            "xla_llvm_disable_expensive_passes": True,
        },
    )


def _set_leaf(tree, path, value):
    """Copy of a nested dict with ``tree[path[0]]...[path[-1]] = value``."""
    head, *rest = path
    return {**tree, head: value if not rest else _set_leaf(tree[head], rest, value)}


def test_offdiagonal_pairs_are_receiver_major_without_self_pairs():
    receivers, senders = offdiagonal_pairs(3)
    np.testing.assert_array_equal(receivers, [0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(senders, [1, 2, 0, 2, 0, 1])


@pytest.mark.parametrize("k", [1, 2, 3, 6, 7])
def test_offdiagonal_takes_the_pairs_in_offdiagonal_pairs_order_without_a_gather(k):
    receivers, senders = offdiagonal_pairs(k)
    x = jnp.arange(2 * k * k * 3, dtype=jnp.float32).reshape(2, k, k, 3)
    np.testing.assert_array_equal(offdiagonal(x), x[:, receivers, senders])
    scalars = x[..., 0]  # pair axes last (axis=-1), as for edge weights
    np.testing.assert_array_equal(offdiagonal(scalars, axis=-1), scalars[:, receivers, senders])
    # Its gradient puts each pair's cotangent back on its (i, j) entry and zero on the diagonal.
    grad = jax.grad(lambda x: jnp.sum(offdiagonal(x) * jnp.arange(1.0, 1 + 3 * k * (k - 1))
                                      .reshape(k * (k - 1), 3)))(x)
    expected = np.zeros((2, k, k, 3), np.float32)
    expected[:, receivers, senders] = np.arange(1.0, 1 + 3 * k * (k - 1)).reshape(-1, 3)
    np.testing.assert_array_equal(grad, expected)
    # No gather forward, no scatter backward: what the deterministic GPU kernels serialise.
    program = str(jax.make_jaxpr(jax.grad(lambda x: offdiagonal(x).sum()))(x))
    assert "gather" not in program and "scatter" not in program
    with pytest.raises(ValueError, match=r"square pair block, got shape \(2, 3, 4\)"):
        offdiagonal(jnp.zeros((2, 3, 4)), axis=-1)


def test_pairwise_dense_gradient_has_no_gather_or_scatter(inputs):
    z, action = inputs
    layer = PairwiseDense(8)
    params = layer.init(jax.random.key(0), z, action)
    program = str(jax.make_jaxpr(jax.grad(
        lambda p: layer.apply(p, z, action).sum()))(params))
    assert "gather" not in program and "scatter" not in program


def test_slot_permutation_equivariance_and_invariance(inputs):
    z, action = inputs
    perm = np.array([2, 0, 3, 1])
    both = jnp.stack([z, z[:, perm]])  # [2, B, K, D]: original and permuted slots

    transition = TransitionModel(**SMALL)
    out = _apply(transition)(_init(transition, z, action), both, action)
    np.testing.assert_allclose(out[1], out[0][:, perm], atol=1e-5)
    assert np.abs(np.asarray(out[0] - out[0][:, perm])).max() > 1e-3  # slots do differ

    reward = RewardModel(**POOLED)
    out = _apply(reward)(_init(reward, z, action), both, action)
    np.testing.assert_allclose(out[1], out[0], atol=1e-5)

    for model in (ValueModel(**POOLED), DiscreteActor(A, **POOLED), ContinuousActor(2, **POOLED)):
        for out_head in jax.tree_util.tree_leaves(_apply(model)(_init(model, z), both)):
            np.testing.assert_allclose(out_head[1], out_head[0], atol=1e-5)


def test_single_slot_receives_exactly_zero_message(inputs):
    z, action = inputs
    gnn = GNN(out_dim=7, **SMALL)
    params = _init(gnn, z[:, :1], action)
    msg = gnn.apply(params, z[:, :1], action, method=GNN.messages)
    assert msg.shape == (B, 1, SMALL["hidden"])
    np.testing.assert_array_equal(msg, 0.0)


def test_messages_sum_edges_from_the_other_slots_only(inputs):
    # On a two-slot graph node 0 receives exactly edge(z_0, z_1); the K-slot message of node i
    # must be the sum of those pair messages over j != i, with no edge(z_i, z_i) term.
    z, action = inputs
    gnn = GNN(out_dim=7, **SMALL)
    params = _init(gnn, z, action)
    messages = _apply(gnn, GNN.messages)
    msg = messages(params, z, action)
    pairs = [(i, j) for i in range(K) for j in range(K)]
    pair_msg = messages(params, jnp.stack([z[:, [i, j]] for i, j in pairs]), action)[:, :, 0]
    for i in range(K):
        expected = sum(pair_msg[p] for p, (r, s) in enumerate(pairs) if r == i and s != i)
        np.testing.assert_allclose(msg[:, i], expected, atol=1e-5)
        self_edge = pair_msg[pairs.index((i, i))]
        assert np.abs(np.asarray(self_edge)).max() > 1e-2  # a leaked self-term would show


@pytest.mark.parametrize("weighted", [False, True])
def test_messages_equal_the_per_edge_mlp_summed_with_edge_weights(inputs, weighted):
    # The edge MLP's last (affine) layer runs on each receiver's pooled edge features; the
    # message must still be sum_j w_ij edge_mlp(h_ij), with the bias counted sum_j w_ij times.
    z, action = inputs
    gnn = GNN(out_dim=7, hidden=16, num_layers=2)
    params = _init(gnn, z, action)
    p = params["params"]
    weights = (jnp.asarray(np.random.default_rng(1).uniform(0, 1, (B, K * (K - 1))),
                           jnp.float32) if weighted else None)
    msg = gnn.apply(params, z, action, weights, method=GNN.messages)
    pre = gnn.apply(params, z, action, method=GNN.edge_preactivations)
    h = jax.nn.relu(jax.vmap(jax.vmap(lambda x: _layer_norm(x, p["edge_in_norm"])))(pre))
    per_edge = MLP([16], 16).apply({"params": p["edge_mlp"]}, h)  # [B, K (K - 1), 16]
    w = np.ones((B, K * (K - 1))) if weights is None else np.asarray(weights)
    expected = (np.asarray(per_edge, np.float64) * w[..., None]).reshape(B, K, K - 1, 16).sum(2)
    np.testing.assert_allclose(msg, expected, atol=1e-5)
    bias = np.asarray(p["edge_mlp"]["out"]["bias"])
    assert np.abs(bias).max() > 1e-2  # a bias counted once instead of K - 1 times would show


def test_mean_over_slots_equals_the_mean_of_the_node_outputs(inputs):
    z, action = inputs
    gnn = GNN(out_dim=7, **SMALL)
    params = _init(gnn, z, action)
    nodes = gnn.apply(params, z, action)
    np.testing.assert_allclose(gnn.apply(params, z, action, mean_over_slots=True),
                               np.asarray(nodes, np.float64).mean(axis=-2), atol=1e-5)
    assert np.abs(np.asarray(params["params"]["node_mlp"]["out"]["bias"])).max() > 1e-2


def _layer_norm(x, p, eps=1e-6):
    mean, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
    return (x - mean) / jnp.sqrt(var + eps) * p["scale"] + p["bias"]


def test_pooled_last_layer_keeps_the_dense_parameters():
    # The same parameters (names, shapes, initial values) with or without pooling, so
    # checkpoints written before the pooled edge layer load and mean the same.
    x = jnp.ones((2, 3, 4))
    mlp = MLP([5], 6)
    plain = mlp.init(jax.random.key(3), x)
    pooled = mlp.init(jax.random.key(3), x, reduce=lambda f: (f.sum(-2), jnp.float32(3)))
    assert jax.tree_util.tree_structure(plain) == jax.tree_util.tree_structure(pooled)
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(pooled),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    summed = mlp.apply(plain, x, reduce=lambda f: (f.sum(-2), jnp.float32(3)))
    np.testing.assert_allclose(summed, mlp.apply(plain, x).sum(-2), atol=1e-5)


@pytest.mark.parametrize("with_action", [True, False])
def test_factored_pairwise_dense_equals_dense_on_concatenation(inputs, with_action):
    z, action = inputs
    action = action if with_action else None
    layer = PairwiseDense(9)
    params = _init(layer, z, action)
    kernel = np.asarray(params["params"]["kernel"], np.float64)
    bias = np.asarray(params["params"]["bias"], np.float64)
    assert kernel.shape == (2 * D + (A if with_action else 0), 9)
    out = layer.apply(params, z, action)
    assert out.shape == (B, K * (K - 1), 9)
    zn = np.asarray(z, np.float64)
    for p, (i, j) in enumerate(zip(*offdiagonal_pairs(K), strict=True)):
        parts = [zn[:, i], zn[:, j]] + ([np.asarray(action, np.float64)] if with_action else [])
        expected = np.concatenate(parts, axis=-1) @ kernel + bias
        np.testing.assert_allclose(out[:, p], expected, atol=1e-5)


def test_all_actions_broadcast_equals_one_action_at_a_time(inputs):
    z, _ = inputs
    reward = RewardModel(**POOLED)
    every_action = jnp.eye(A)[:, None, :]  # [A, 1, A] broadcasts against the batch [B]
    params = _init(reward, z, every_action)
    r_all = _apply(reward)(params, z, every_action)
    assert r_all.shape == (A, B)
    one_at_a_time = jax.jit(
        jax.vmap(lambda a: reward.apply(params, z, jnp.broadcast_to(a, (B, A))))
    )(jnp.eye(A))
    np.testing.assert_allclose(r_all, one_at_a_time, atol=1e-5)
    assert np.abs(np.asarray(r_all[0] - r_all[1])).max() > 1e-4  # the action matters

    transition = TransitionModel(**SMALL)
    t_all = jax.eval_shape(transition.apply, _init(transition, z, every_action), z, every_action)
    assert t_all.shape == (A, B, K, D)


@pytest.mark.parametrize("in_edges,in_nodes", [(True, True), (False, True), (True, False)])
def test_action_switches_remove_the_action_input(inputs, in_edges, in_nodes):
    z, action = inputs
    gnn = GNN(out_dim=7, action_in_edges=in_edges, action_in_nodes=in_nodes, **SMALL)
    params = _init(gnn, z, action)
    hidden = SMALL["hidden"]
    assert params["params"]["edge_in"]["kernel"].shape == (2 * D + A * in_edges, hidden)
    node_kernel = params["params"]["node_mlp"]["hidden_0"]["kernel"]
    assert node_kernel.shape == (D + A * in_nodes + hidden, hidden)

    edge_grad = jax.grad(lambda a: gnn.apply(params, z, a, method=GNN.edge_preactivations).sum())(
        action
    )
    assert (np.abs(np.asarray(edge_grad)).max() > 0) == in_edges


def test_gnn_without_any_action_input_ignores_the_action(inputs):
    z, action = inputs
    gnn = GNN(out_dim=7, action_in_edges=False, action_in_nodes=False, **SMALL)
    params = _init(gnn, z, action)
    grad = jax.grad(lambda a: gnn.apply(params, z, a).sum())(action)
    np.testing.assert_array_equal(grad, 0.0)


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    mean = jnp.array([[0.3, -0.8, 0.0], [1.2, 0.1, -0.4]])
    log_std = jnp.array([[-1.0, -0.5, -2.0], [-0.7, -1.5, -1.2]])
    action, log_prob = sample_tanh_gaussian(mean, log_std, jax.random.key(9))
    assert action.shape == (2, 3) and log_prob.shape == (2,)
    u = np.arctanh(np.asarray(action, np.float64))
    std = np.exp(np.asarray(log_std, np.float64))
    gaussian = (
        -0.5 * ((u - np.asarray(mean, np.float64)) / std) ** 2
        - np.log(std)
        - 0.5 * np.log(2 * np.pi)
    )
    expected = np.sum(gaussian - np.log(1.0 - np.tanh(u) ** 2), axis=-1)
    np.testing.assert_allclose(log_prob, expected, rtol=1e-4, atol=1e-4)


def test_tanh_gaussian_log_prob_is_stable_when_tanh_saturates():
    # At u = 10, 1 - tanh(u)^2 = 8.2e-9 is lost in float32 but the softplus form keeps it.
    mean = jnp.full((1, 2), 10.0)
    log_std = jnp.full((1, 2), LOG_STD_MIN)
    _, log_prob = sample_tanh_gaussian(mean, log_std, jax.random.key(10))
    # (numpy's float32 tanh: XLA:CPU's approximation, with the test suite's fast-compile
    # flags, can round tanh(10) to 0.9999998 instead)
    with np.errstate(divide="ignore"):
        assert not np.isfinite(np.log(1.0 - np.tanh(np.float32(10.0)) ** 2))
    # std = e^-20 puts u within 1e-8 of the mean, so only the Gaussian's eps^2 term is random.
    eps = np.asarray(jax.random.normal(jax.random.key(10), (1, 2)), np.float64)
    expected = np.sum(
        -0.5 * eps**2 - LOG_STD_MIN - 0.5 * np.log(2 * np.pi) - np.log(1.0 - np.tanh(10.0) ** 2)
    )
    np.testing.assert_allclose(log_prob[0], expected, rtol=1e-5)
    np.testing.assert_allclose(deterministic_action(mean), np.tanh(10.0), rtol=1e-6)


def test_log_std_is_clipped(inputs):
    z, _ = inputs
    actor = ContinuousActor(3, **POOLED)
    params = _init(actor, z)
    head = ("params", "log_std_head", "out")
    params = _set_leaf(params, (*head, "kernel"), jnp.zeros((POOLED["head_hidden"], 3)))
    params = _set_leaf(params, (*head, "bias"), jnp.array([50.0, -50.0, 0.5]))
    _, log_std = actor.apply(params, z)
    np.testing.assert_allclose(log_std, np.tile([LOG_STD_MAX, LOG_STD_MIN, 0.5], (B, 1)), rtol=1e-6)


def test_bfloat16_matmuls_stay_close_to_float32(inputs):
    z, action = inputs
    params = _init(TransitionModel(**SMALL), z, action)
    bf16 = TransitionModel(**SMALL, dtype=jnp.bfloat16)
    bf16_shapes = jax.eval_shape(bf16.init, jax.random.key(0), z, action)
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(bf16_shapes))
    reference = _apply(TransitionModel(**SMALL))(params, z, action)
    fast = _apply(bf16)(params, z, action)
    assert fast.dtype == jnp.float32
    delta, fast_delta = reference - z, fast - z
    scale = float(jnp.abs(delta).max())
    np.testing.assert_allclose(fast_delta, delta, atol=0.03 * scale)
    assert float(jnp.abs(fast_delta - delta).max()) > 0  # bf16 really was used


def test_bfloat16_models_return_unrounded_float32(inputs):
    # With bf16 matmuls the last layer still accumulates and returns float32: a value head
    # rounded to bf16 moves in steps of 2^-8 near 0.9, as large as the spread of Q over
    # actions that the actor follows (session 37). Rounded, every output would equal its
    # own bf16 rounding; unrounded, (almost) none does. Compiled without XLA's licence to
    # skip roundings (xla_allow_excess_precision, on by default, under which XLA may add the
    # bias in float32 after a rounded product and so move the output off the grid): the
    # program's own precision.
    _, action = inputs
    strict = {"xla_allow_excess_precision": False}
    rng = np.random.default_rng(3)
    many = jnp.asarray(rng.normal(size=(64, K, D)), jnp.float32)
    for model, args in (
        (ValueModel(**POOLED, dtype=jnp.bfloat16), (many,)),
        (RewardModel(**POOLED, dtype=jnp.bfloat16), (many, action[:1])),
        (MLP([8], 3, dtype=jnp.bfloat16), (many.reshape(64, K * D),)),
    ):
        out = jax.jit(model.apply, compiler_options=strict)(_init(model, *args), *args)
        assert out.dtype == jnp.float32
        on_grid = out == out.astype(jnp.bfloat16).astype(jnp.float32)
        assert float(on_grid.mean()) < 0.1, (type(model).__name__, float(on_grid.mean()))


def test_mlp_output_layer_is_a_dense_layer():
    # The output layer is PooledDense with count 1 (for the float32 accumulation above); its
    # parameters and, in float32, its numbers are those of nn.Dense, so checkpoints written
    # before the change load and give the same outputs.
    import flax.linen as nn

    x = jnp.asarray(np.random.default_rng(4).normal(size=(5, 7)), jnp.float32)
    mlp = MLP([6], 4, layer_norm=False)
    params = _init(mlp, x)
    hidden = params["params"]["hidden_0"]
    out = params["params"]["out"]
    expected = nn.Dense(4).apply({"params": out},
                                 nn.relu(nn.Dense(6).apply({"params": hidden}, x)))
    np.testing.assert_array_equal(_apply(mlp)(params, x), expected)


def test_mlp_layers_and_layer_norm_switch():
    x = jnp.zeros((2, 3, 4))
    params = jax.eval_shape(MLP([8, 8], 5).init, jax.random.key(0), x)["params"]
    assert sorted(params) == ["hidden_0", "hidden_1", "norm_0", "norm_1", "out"]
    assert params["out"]["kernel"].shape == (8, 5)
    assert jax.eval_shape(MLP([8, 8], 5).apply, {"params": params}, x).shape == (2, 3, 5)
    plain = jax.eval_shape(MLP([8, 8], 5, layer_norm=False).init, jax.random.key(0), x)
    assert sorted(plain["params"]) == ["hidden_0", "hidden_1", "out"]
