"""Graph networks of ROCA: transition, reward, value and actor models (paper eqs. 5-8).

Every model reads a set of K slots ``z: [batch..., K, D]`` as a complete graph without
self-edges, C-SWM style: an edge MLP ``edge(z_i, z_j, a)`` on every ordered pair i != j, the
messages summed per receiving node i, and a node MLP ``node(z_i, a, sum_j edge)``. The action
is a flat vector (one-hot for discrete actions) copied to every node and edge.

The batch dims of ``z`` and ``action`` broadcast against each other, so the critic can score
every action at once without copying the slots: ``z: [B, K, D]`` with
``action: [A, 1, A]`` (the identity, one row per action) gives outputs ``[A, B, ...]``, and the
action-independent part of the edge computation runs only once per state.

``dtype`` is the computation dtype of every matmul (``None`` keeps float32; ``jnp.bfloat16``
for fast matmuls on accelerators); parameters stay in ``param_dtype``, LayerNorm computes in
float32 and every model returns float32.
"""

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

Dtype = Any

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class MLP(nn.Module):
    """Hidden layers Dense -> LayerNorm -> ReLU, then a linear Dense to ``out_dim``.

    ``[..., F] -> [..., out_dim]`` (float32).
    """

    hidden: Sequence[int]
    out_dim: int
    layer_norm: bool = True
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, reduce=None) -> jax.Array:
        """``reduce``: None, or ``features [..., F] -> (pooled [..., F'], count [..., 1])``, a
        weighted sum of rows with its summed weights. Since the last layer is affine,
        ``sum_r w_r (x_r W + b) = (sum_r w_r x_r) W + (sum_r w_r) b``: with ``reduce`` the
        MLP returns that pooled output, running the last matmul on the pooled rows only.
        The parameters are the same either way."""
        for i, width in enumerate(self.hidden):
            x = nn.Dense(width, dtype=self.dtype, param_dtype=self.param_dtype, name=f"hidden_{i}")(
                x
            )
            if self.layer_norm:
                x = nn.LayerNorm(dtype=jnp.float32, param_dtype=self.param_dtype, name=f"norm_{i}")(
                    x
                )
            x = nn.relu(x)
        # The last layer's product comes out in float32 whatever ``dtype`` is: rounded to
        # bfloat16, a value near 0.9 could only move in steps of 2^-8 = 0.0039, about the
        # spread of Object Reaching's Q over actions (0.01-0.03) and above the greedy
        # action's gap to the best of 32 (0.002-0.009; session 37). A bf16 product cast to
        # float32 afterwards is rounded or not at XLA's choice (xla_allow_excess_precision);
        # this asks for float32 in the program itself.
        if reduce is None:
            count = jnp.float32(1)
        else:
            x, count = reduce(x.astype(jnp.float32))
        x = PooledDense(self.out_dim, dtype=self.dtype, param_dtype=self.param_dtype,
                        name="out")(x, count)
        return x


class PooledDense(nn.Module):
    """``x W + count b``: a Dense (the same ``kernel [F, out]`` and ``bias [out]``, initialised
    as ``nn.Dense`` initialises them) applied to a sum of ``count`` rows, so that it equals
    the sum of the Dense of each row (``count`` 1: a Dense). ``x: [..., F]``, ``count:
    [..., 1]`` or a scalar -> ``[..., out]`` in float32: with ``dtype`` bfloat16 the product
    takes bfloat16 operands and accumulates and returns float32, unrounded."""

    features: int
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, count: jax.Array) -> jax.Array:
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (x.shape[-1], self.features), self.param_dtype)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,),
                          self.param_dtype)
        x, kernel = nn.dtypes.promote_dtype(x, kernel, dtype=self.dtype)
        y = jax.lax.dot_general(x, kernel, (((x.ndim - 1,), (0,)), ((), ())),
                                preferred_element_type=jnp.float32)
        return y + jnp.asarray(count, jnp.float32) * bias.astype(jnp.float32)


def offdiagonal_pairs(num_slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Receiver and sender indices ``(i, j)`` of all ordered pairs i != j, receiver-major.

    Pair ``p = i * (K - 1) + m`` holds receiver i and its m-th sender, so reshaping a
    ``[..., K * (K - 1), H]`` edge array to ``[..., K, K - 1, H]`` groups each node's incoming
    edges. Self-pairs are never built, so no self-message can leak into the sum.
    """
    receivers, senders = np.nonzero(~np.eye(num_slots, dtype=bool))
    return receivers, senders


def offdiagonal(pairwise: jax.Array, axis: int = -2) -> jax.Array:
    """The off-diagonal entries of ``pairwise: [..., K, K, *rest]`` (pair axes at ``axis - 1``
    and ``axis``), receiver-major as :func:`offdiagonal_pairs`: ``[..., K * (K - 1), *rest]``.

    Built from a reshape and two slices, not from a gather by the pair indices: the diagonal
    of a row-major ``K x K`` block sits at flat positions ``i (K + 1)``, so dropping the first
    entry and viewing the remaining ``K^2 - 1`` as ``(K - 1) x (K + 1)`` puts every diagonal
    entry but the first in the last column. A gather's gradient is a scatter-add, which
    XLA's deterministic GPU kernels (``--xla_gpu_deterministic_ops``, on by default here)
    serialise; a slice's gradient is a pad."""
    axis = axis % pairwise.ndim
    k = pairwise.shape[axis]
    if pairwise.shape[axis - 1] != k:
        raise ValueError(f"offdiagonal needs a square pair block, got shape {pairwise.shape}")
    lead, rest = pairwise.shape[: axis - 1], pairwise.shape[axis + 1:]
    flat = pairwise.reshape(*lead, k * k, *rest)
    tail = jax.lax.slice_in_dim(flat, 1, k * k, axis=axis - 1)
    grid = tail.reshape(*lead, k - 1, k + 1, *rest)
    kept = jax.lax.slice_in_dim(grid, 0, k, axis=axis)
    return kept.reshape(*lead, k * (k - 1), *rest)


class PairwiseDense(nn.Module):
    """First edge layer: a Dense on ``concat(z_i, z_j, a)`` for every ordered pair i != j.

    The kernel is the one a Dense on the concatenation would hold, ``[2D (+A), features]``
    (rows: receiver, sender, action), but the product is factored as
    ``W_i z_i + W_j z_j + W_a a + b``: the per-slot projections cost ``O(K)`` matmuls instead of
    ``O(K^2)``, and the action term is computed once per action rather than once per edge.

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` or None
    -> ``[batch..., K * (K - 1), features]`` (pairs ordered as in :func:`offdiagonal_pairs`).
    """

    features: int
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array | None) -> jax.Array:
        slot_dim = z.shape[-1]
        in_dim = 2 * slot_dim + (0 if action is None else action.shape[-1])
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (in_dim, self.features), self.param_dtype
        )
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), self.param_dtype)
        z, kernel, bias = nn.dtypes.promote_dtype(z, kernel, bias, dtype=self.dtype)
        receiver_proj = z @ kernel[:slot_dim] + bias
        sender_proj = z @ kernel[slot_dim : 2 * slot_dim]
        # [..., K, 1, F] + [..., 1, K, F]: every (receiver, sender) pair, then the i != j ones.
        pre = offdiagonal(receiver_proj[..., :, None, :] + sender_proj[..., None, :, :])
        if action is not None:
            (action,) = nn.dtypes.promote_dtype(action, dtype=kernel.dtype)
            pre = pre + (action @ kernel[2 * slot_dim :])[..., None, :]
        return pre


class GNN(nn.Module):
    """Message passing on the complete graph of K slots without self-edges (paper eq. 5).

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` or None -> ``[batch..., K, out_dim]``.

    Edge and node models are MLPs of ``num_layers`` hidden layers of width ``hidden``; the edge
    output (the message) has width ``hidden``. The edge MLP's last layer is affine, so it runs
    on each receiver's summed edge features rather than on every edge (the same function,
    about a quarter fewer FLOPs per update at the paper's sizes; ``MLP``'s ``reduce``). With
    ``action_in_edges`` (``action_in_nodes``) False, or ``action=None``, the action is not an
    input of the edge (node) model at all.
    """

    out_dim: int
    hidden: int = 512
    num_layers: int = 3
    action_in_edges: bool = True
    action_in_nodes: bool = True
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def setup(self):
        if self.num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {self.num_layers}")
        self.edge_in = PairwiseDense(self.hidden, dtype=self.dtype, param_dtype=self.param_dtype)
        self.edge_in_norm = nn.LayerNorm(dtype=jnp.float32, param_dtype=self.param_dtype)
        # The pairwise layer is the edge MLP's first hidden layer; this MLP holds the rest.
        self.edge_mlp = MLP(
            [self.hidden] * (self.num_layers - 1),
            self.hidden,
            dtype=self.dtype,
            param_dtype=self.param_dtype,
        )
        self.node_mlp = MLP(
            [self.hidden] * self.num_layers,
            self.out_dim,
            dtype=self.dtype,
            param_dtype=self.param_dtype,
        )

    def edge_preactivations(self, z: jax.Array, action: jax.Array | None) -> jax.Array:
        """First edge-layer pre-activations ``[batch..., K * (K - 1), hidden]``."""
        return self.edge_in(z, action if self.action_in_edges else None)

    def messages(self, z: jax.Array, action: jax.Array | None,
                 edge_weights: jax.Array | None = None) -> jax.Array:
        """Aggregated messages ``sum_{j != i} w_ij edge(z_i, z_j, a)``: ``[batch..., K, hidden]``.

        ``edge_weights``: ``[batch..., K (K - 1)]`` in ``offdiagonal_pairs`` order, or None
        (every ``w_ij = 1``; the sparse-interaction variants of :mod:`roca_jax.sparse` pass
        them)."""
        h = nn.relu(self.edge_in_norm(self.edge_preactivations(z, action)))
        num_slots = z.shape[-2]

        def per_receiver(x):  # [..., K (K - 1), F] -> [..., K, F]
            return x.reshape(*x.shape[:-2], num_slots, num_slots - 1, x.shape[-1]).sum(axis=-2)

        def reduce(features):
            # The edge MLP's last layer is affine, so it runs once per receiver on the
            # (weighted) sum of its incoming edges' features, not once per edge.
            if edge_weights is None:
                return per_receiver(features), jnp.float32(num_slots - 1)
            w = edge_weights[..., None].astype(features.dtype)
            return per_receiver(features * w), per_receiver(w)

        return self.edge_mlp(h, reduce=reduce)

    def __call__(self, z: jax.Array, action: jax.Array | None = None,
                 edge_weights: jax.Array | None = None, mean_over_slots: bool = False
                 ) -> jax.Array:
        """Node outputs ``[batch..., K, out_dim]``, or with ``mean_over_slots`` their mean
        over the K slots, ``[batch..., out_dim]`` (the node MLP's last, affine layer then
        runs once on the mean of its inputs instead of once per slot)."""
        msg = self.messages(z, action, edge_weights)
        use_action = action is not None and self.action_in_nodes
        batch = jnp.broadcast_shapes(
            z.shape[:-2], msg.shape[:-2], action.shape[:-1] if use_action else ()
        )
        num_slots = z.shape[-2]
        parts = [jnp.broadcast_to(z, (*batch, *z.shape[-2:]))]
        if use_action:
            parts.append(
                jnp.broadcast_to(action[..., None, :], (*batch, num_slots, action.shape[-1]))
            )
        parts.append(jnp.broadcast_to(msg, (*batch, *msg.shape[-2:])))
        nodes = jnp.concatenate(parts, axis=-1)
        if mean_over_slots:
            return self.node_mlp(nodes, reduce=lambda f: (f.mean(axis=-2), jnp.float32(1)))
        return self.node_mlp(nodes)


class TransitionModel(nn.Module):
    """Residual next-slot prediction ``z + delta`` with ``delta = GNN(z, a)`` (paper eq. 5).

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` -> ``[batch..., K, D]`` (the predicted
    next slots; ``delta`` is their difference from ``z``).
    """

    hidden: int = 512
    num_layers: int = 3
    action_in_edges: bool = True
    action_in_nodes: bool = True
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array) -> jax.Array:
        delta = GNN(
            z.shape[-1],
            self.hidden,
            self.num_layers,
            self.action_in_edges,
            self.action_in_nodes,
            self.dtype,
            self.param_dtype,
            name="gnn",
        )(z, action)
        return z.astype(jnp.float32) + delta


class _PooledGNN(nn.Module):
    """GNN node embeddings ``[batch..., K, embed_dim]`` averaged over the K slots."""

    embed_dim: int
    hidden: int
    num_layers: int
    action_in_edges: bool
    action_in_nodes: bool
    dtype: Dtype | None
    param_dtype: Dtype

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array | None) -> jax.Array:
        embed = GNN(
            self.embed_dim,
            self.hidden,
            self.num_layers,
            self.action_in_edges,
            self.action_in_nodes,
            self.dtype,
            self.param_dtype,
            name="gnn",
        )(z, action, mean_over_slots=True)
        return embed


def _trunk(model, z, action=None, action_in_edges=False, action_in_nodes=False):
    """The pooled GNN trunk ``[batch..., embed_dim]`` of a reward/value/actor ``model``, built
    inside its compact ``__call__`` (so it is the submodule "trunk" of that model)."""
    return _PooledGNN(
        model.embed_dim,
        model.hidden,
        model.num_layers,
        action_in_edges,
        action_in_nodes,
        model.dtype,
        model.param_dtype,
        name="trunk",
    )(z, action)


def _head(model, pooled, out_dim: int, name: str):
    """A one-hidden-layer MLP head of ``model`` on the pooled embedding."""
    return MLP(
        [model.head_hidden], out_dim, dtype=model.dtype, param_dtype=model.param_dtype, name=name
    )(pooled)


class RewardModel(nn.Module):
    """``R(z, a) = MLP(mean_i embed_i)`` with action-conditioned GNN embeddings (paper eq. 6).

    ``z: [batch..., K, D]``, ``action: [batch..., A]`` -> ``[batch...]``.
    """

    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    action_in_edges: bool = True
    action_in_nodes: bool = True
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array) -> jax.Array:
        pooled = _trunk(self, z, action, self.action_in_edges, self.action_in_nodes)
        return _head(self, pooled, 1, "head")[..., 0]


class ValueModel(nn.Module):
    """``V(z) = MLP(mean_i embed_i)`` with action-free GNN embeddings (paper eq. 7).

    ``z: [batch..., K, D]`` -> ``[batch...]``.
    """

    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        pooled = _trunk(self, z)
        return _head(self, pooled, 1, "head")[..., 0]


class DiscreteActor(nn.Module):
    """Categorical policy logits from action-free GNN embeddings (paper eq. 8).

    ``z: [batch..., K, D]`` -> logits ``[batch..., num_actions]``.
    """

    num_actions: int
    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        pooled = _trunk(self, z)
        return _head(self, pooled, self.num_actions, "head")


class ContinuousActor(nn.Module):
    """Tanh-Gaussian policy parameters from action-free GNN embeddings (paper eq. 8).

    ``z: [batch..., K, D]`` -> ``(mean, log_std)``, each ``[batch..., action_dim]``, with
    ``log_std`` clipped to ``[LOG_STD_MIN, LOG_STD_MAX]`` = [-20, 2]. Mean and log-std have
    separate heads, as ``MLP_mu`` and ``MLP_sigma`` in the paper.
    """

    action_dim: int
    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        pooled = _trunk(self, z)
        mean = _head(self, pooled, self.action_dim, "mean_head")
        log_std = _head(self, pooled, self.action_dim, "log_std_head")
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def sample_tanh_gaussian(
    mean: jax.Array, log_std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample ``a = tanh(mean + std * eps)`` and its log-density.

    ``mean, log_std: [batch..., A]`` -> ``(action [batch..., A], log_prob [batch...])``.
    The change of variables subtracts ``log(1 - tanh(u)^2)``, written as
    ``2 * (log 2 - u - softplus(-2u))``, which stays finite where ``tanh(u)`` rounds to +-1.
    """
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + jnp.exp(log_std) * eps
    gaussian = -0.5 * jnp.square(eps) - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(gaussian - log_det, axis=-1)


def deterministic_action(mean: jax.Array) -> jax.Array:
    """Evaluation action of the tanh-Gaussian policy, ``tanh(mean)``: ``[batch..., A]``."""
    return jnp.tanh(mean)
