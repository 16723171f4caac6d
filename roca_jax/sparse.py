"""ROCA with explicitly sparse interactions (paper appendix "Sparse Interactions Modeling").

Both variants multiply every message of the transition, reward, value and actor GNNs by an
interaction weight, ``node(z_i, a, sum_{j != i} w_ij edge(z_i, z_j, a))``:

* ``roca_sparse_gnn`` -- an extra GNN, ``Interaction_GNN``, whose node model gives a weight
  ``0 <= w_i <= 1`` per object (a sigmoid); the message ``j -> i`` is scaled by ``w_i w_j``.
  No extra loss: the weights learn through the loss of the model they belong to.
* ``roca_sparse_srics`` -- an edge model, ``Interaction_SRICS``, gives the logit of a Bernoulli
  ``w_ij`` per ordered pair; the messages are scaled by the Bernoulli parameter itself (the
  paper: "we use w_ij as a multiplier"), or, as a switch, by a relaxed (binary-concrete) or
  straight-through hard sample of it. A KL divergence to a Bernoulli prior (p = 0.05, as SRICS)
  is added to the critic, actor and world-model losses: :func:`srics_kl`, and the wrapped losses
  :func:`srics_world_model_loss`, :func:`srics_critic_loss`, :func:`srics_actor_loss`.

Choices the paper leaves open, written down here:

* every one of the four models (transition, reward, value, actor) owns its interaction model,
  trained by that model's loss -- so each model keeps the call signature of its dense
  counterpart in :mod:`roca_jax.networks`, and :func:`make_sparse_models` returns a
  :class:`roca_jax.losses.Models` that every loss of :mod:`roca_jax.losses` accepts unchanged;
* the interaction model reads the same inputs as its model: the slots, and the action for the
  action-conditioned transition and reward (``SparseConfig.uses_action``);
* its size defaults to that of the model's own edge/node MLPs;
* the SRICS KL is taken on the batch's observations (and actions) for every model, averaged
  over edges and batch (``kl_reduce="sum"``: summed over edges), with coefficient 1 by default.

Sampled SRICS weights need a random stream ``"edges"``; the losses of :mod:`roca_jax.losses`
apply the models without one, which gives the deterministic weights. :func:`with_edge_rng`
binds a key to a :class:`Models` so those losses draw samples.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from roca_jax.losses import (
    Models,
    Transition,
    action_vector,
    actor_loss,
    assemble_models,
    critic_loss,
    world_model_loss,
)
from roca_jax.networks import (
    GNN,
    LOG_STD_MAX,
    LOG_STD_MIN,
    MLP,
    PairwiseDense,
    offdiagonal,
)

Dtype = Any
Params = Any
Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class SparseConfig:
    """The interaction model of a sparse GNN.

    ``sparsity``: ``"gnn"`` (per-object weights) or ``"srics"`` (per-edge Bernoulli);
    ``hidden``/``num_layers``: its MLP sizes (None: the host model's);
    ``uses_action``: action-conditioned models pass their action to it;
    ``edge_sample`` (SRICS): ``"probs"`` multiplies by the Bernoulli parameter, ``"relaxed"`` by
    a binary-concrete sample at ``temperature``, ``"straight_through"`` by its hard 0/1 value
    with the relaxed gradient; sampling needs the ``"edges"`` rng, else it falls back to probs.
    """

    sparsity: Literal["gnn", "srics"] = "gnn"
    hidden: int | None = None
    num_layers: int | None = None
    uses_action: bool = True
    edge_sample: Literal["probs", "relaxed", "straight_through"] = "probs"
    temperature: float = 0.5


def pair_weights(object_weights: jax.Array) -> jax.Array:
    """``w_i w_j`` for every ordered pair i != j: ``[batch..., K] -> [batch..., K (K - 1)]``
    (receiver-major, as :func:`roca_jax.networks.offdiagonal_pairs`)."""
    return offdiagonal(object_weights[..., :, None] * object_weights[..., None, :], axis=-1)


def sample_edges(logits: jax.Array, key: jax.Array | None,
                 mode: Literal["probs", "relaxed", "straight_through"] = "probs",
                 temperature: float = 0.5) -> jax.Array:
    """Edge weights from Bernoulli logits: ``sigmoid(logits)`` (``"probs"``, or no key), a
    binary-concrete sample ``sigmoid((logits + log u - log(1 - u)) / temperature)``,
    ``u ~ U(0, 1)`` (``"relaxed"``), or that sample rounded at 0.5 in the forward pass with the
    relaxed gradient (``"straight_through"``)."""
    if mode == "probs" or key is None:
        return jax.nn.sigmoid(logits)
    u = jax.random.uniform(key, logits.shape, jnp.float32, 1e-6, 1.0 - 1e-6)
    relaxed = jax.nn.sigmoid((logits + jnp.log(u) - jnp.log1p(-u)) / temperature)
    if mode == "relaxed":
        return relaxed
    hard = (relaxed > 0.5).astype(relaxed.dtype)
    return relaxed + jax.lax.stop_gradient(hard - relaxed)


class ObjectInteraction(nn.Module):
    """``Interaction_GNN``: a GNN whose node model gives one weight per object,
    ``w = sigmoid(GNN(z, a))``: ``z: [batch..., K, D]`` -> ``[batch..., K]`` in [0, 1]."""

    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array | None = None) -> jax.Array:
        out = GNN(1, self.hidden, self.num_layers, dtype=self.dtype,
                  param_dtype=self.param_dtype, name="gnn")(z, action)
        return jax.nn.sigmoid(out[..., 0])


class EdgeInteraction(nn.Module):
    """``Interaction_SRICS``: an edge MLP giving the Bernoulli logit of every ordered pair,
    ``z: [batch..., K, D]`` -> ``[batch..., K (K - 1)]``."""

    hidden: int = 512
    num_layers: int = 3
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array | None = None) -> jax.Array:
        h = PairwiseDense(self.hidden, self.dtype, self.param_dtype, name="edge_in")(z, action)
        h = nn.relu(nn.LayerNorm(dtype=jnp.float32, param_dtype=self.param_dtype,
                                 name="edge_in_norm")(h))
        return MLP([self.hidden] * (self.num_layers - 1), 1, dtype=self.dtype,
                   param_dtype=self.param_dtype, name="edge_mlp")(h)[..., 0]


class SparseGNN(nn.Module):
    """A :class:`roca_jax.networks.GNN` whose messages are scaled by its interaction model's
    weights (submodules ``"gnn"`` and ``"interaction"``). ``z: [batch..., K, D]``, ``action``
    or None -> ``[batch..., K, out_dim]``.
    """

    out_dim: int
    hidden: int = 512
    num_layers: int = 3
    action_in_edges: bool = True
    action_in_nodes: bool = True
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def setup(self):
        s = self.sparse
        size = dict(hidden=s.hidden or self.hidden, num_layers=s.num_layers or self.num_layers,
                    dtype=self.dtype, param_dtype=self.param_dtype)
        self.gnn = GNN(self.out_dim, self.hidden, self.num_layers, self.action_in_edges,
                       self.action_in_nodes, self.dtype, self.param_dtype)
        if s.sparsity == "gnn":
            self.interaction = ObjectInteraction(**size)
        elif s.sparsity == "srics":
            self.interaction = EdgeInteraction(**size)
        else:
            raise ValueError(f"unknown sparsity {s.sparsity!r}; expected 'gnn' or 'srics'")

    def _interaction_input(self, action):
        return action if self.sparse.uses_action else None

    def edge_weights(self, z: jax.Array, action: jax.Array | None = None) -> jax.Array:
        """The multipliers of the messages, ``[batch..., K (K - 1)]``."""
        out = self.interaction(z, self._interaction_input(action))
        if self.sparse.sparsity == "gnn":
            return pair_weights(out)
        key = self.make_rng("edges") if (self.sparse.edge_sample != "probs"
                                         and self.has_rng("edges")) else None
        return sample_edges(out, key, self.sparse.edge_sample, self.sparse.temperature)

    def edge_logits(self, z: jax.Array, action: jax.Array | None = None) -> jax.Array:
        """SRICS Bernoulli logits ``[batch..., K (K - 1)]`` (for the KL term)."""
        if self.sparse.sparsity != "srics":
            raise ValueError("edge_logits needs sparsity='srics'")
        return self.interaction(z, self._interaction_input(action))

    def __call__(self, z: jax.Array, action: jax.Array | None = None,
                 mean_over_slots: bool = False) -> jax.Array:
        """``[batch..., K, out_dim]``, or their mean over slots (``GNN``'s ``mean_over_slots``)."""
        return self.gnn(z, action, self.edge_weights(z, action), mean_over_slots)


class SparseTransitionModel(nn.Module):
    """Sparse counterpart of :class:`roca_jax.networks.TransitionModel`: ``z + SparseGNN(z, a)``.
    ``[batch..., K, D]``, ``[batch..., A]`` -> ``[batch..., K, D]``."""

    hidden: int = 512
    num_layers: int = 3
    action_in_edges: bool = True
    action_in_nodes: bool = True
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def _net(self, slot_dim):
        return SparseGNN(slot_dim, self.hidden, self.num_layers, self.action_in_edges,
                         self.action_in_nodes, self.sparse, self.dtype, self.param_dtype,
                         name="gnn")

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array, edge_logits: bool = False) -> jax.Array:
        net = self._net(z.shape[-1])
        if edge_logits:
            return net.edge_logits(z, action)
        return z.astype(jnp.float32) + net(z, action)

    def edge_logits(self, z: jax.Array, action: jax.Array) -> jax.Array:
        """SRICS logits ``[batch..., K (K - 1)]`` of this model's interaction model."""
        return self(z, action, edge_logits=True)


class _SparsePooledModel(nn.Module):
    """Mean of sparse-GNN node embeddings, then one-hidden-layer MLP heads (``heads``:
    name -> output size). Returns a dict name -> ``[batch..., size]``."""

    heads: tuple[tuple[str, int], ...]
    embed_dim: int
    hidden: int
    num_layers: int
    head_hidden: int
    action_in_edges: bool
    action_in_nodes: bool
    sparse: SparseConfig
    dtype: Dtype | None
    param_dtype: Dtype

    def setup(self):
        self.trunk = SparseGNN(self.embed_dim, self.hidden, self.num_layers,
                               self.action_in_edges, self.action_in_nodes, self.sparse,
                               self.dtype, self.param_dtype)
        self.head_mlps = {name: MLP([self.head_hidden], size, dtype=self.dtype,
                                    param_dtype=self.param_dtype) for name, size in self.heads}

    def __call__(self, z, action=None):
        pooled = self.trunk(z, action, mean_over_slots=True)
        return {name: mlp(pooled) for name, mlp in self.head_mlps.items()}

    def edge_logits(self, z, action=None):
        return self.trunk.edge_logits(z, action)


def _pooled(model, heads, action_in_edges=False, action_in_nodes=False):
    return _SparsePooledModel(heads, model.embed_dim, model.hidden, model.num_layers,
                              model.head_hidden, action_in_edges, action_in_nodes,
                              model.sparse, model.dtype, model.param_dtype, name="net")


class SparseRewardModel(nn.Module):
    """Sparse :class:`roca_jax.networks.RewardModel`: ``[batch..., K, D]``, ``[batch..., A]``
    -> ``[batch...]``."""

    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    action_in_edges: bool = True
    action_in_nodes: bool = True
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def _net(self):
        return _pooled(self, (("head", 1),), self.action_in_edges, self.action_in_nodes)

    @nn.compact
    def __call__(self, z: jax.Array, action: jax.Array, edge_logits: bool = False) -> jax.Array:
        net = self._net()
        return net.edge_logits(z, action) if edge_logits else net(z, action)["head"][..., 0]

    def edge_logits(self, z: jax.Array, action: jax.Array) -> jax.Array:
        """SRICS logits ``[batch..., K (K - 1)]`` of this model's interaction model."""
        return self(z, action, edge_logits=True)


class SparseValueModel(nn.Module):
    """Sparse :class:`roca_jax.networks.ValueModel`: ``[batch..., K, D]`` -> ``[batch...]``."""

    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, z: jax.Array, edge_logits: bool = False) -> jax.Array:
        net = _pooled(self, (("head", 1),))
        return net.edge_logits(z) if edge_logits else net(z)["head"][..., 0]

    def edge_logits(self, z: jax.Array) -> jax.Array:
        """SRICS logits ``[batch..., K (K - 1)]`` of this model's interaction model."""
        return self(z, edge_logits=True)


class SparseDiscreteActor(nn.Module):
    """Sparse :class:`roca_jax.networks.DiscreteActor`: ``[batch..., K, D]`` -> logits
    ``[batch..., num_actions]``."""

    num_actions: int
    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def _net(self):
        return _pooled(self, (("head", self.num_actions),))

    @nn.compact
    def __call__(self, z: jax.Array, edge_logits: bool = False) -> jax.Array:
        net = self._net()
        return net.edge_logits(z) if edge_logits else net(z)["head"]

    def edge_logits(self, z: jax.Array) -> jax.Array:
        """SRICS logits ``[batch..., K (K - 1)]`` of this model's interaction model."""
        return self(z, edge_logits=True)


class SparseContinuousActor(nn.Module):
    """Sparse :class:`roca_jax.networks.ContinuousActor`: ``(mean, log_std)``, each
    ``[batch..., action_dim]``, log-std clipped to [-20, 2]."""

    action_dim: int
    embed_dim: int = 512
    hidden: int = 512
    num_layers: int = 3
    head_hidden: int = 512
    sparse: SparseConfig = SparseConfig()
    dtype: Dtype | None = None
    param_dtype: Dtype = jnp.float32

    def _net(self):
        return _pooled(self, (("mean_head", self.action_dim), ("log_std_head", self.action_dim)))

    @nn.compact
    def __call__(self, z: jax.Array, edge_logits: bool = False):
        net = self._net()
        if edge_logits:
            return net.edge_logits(z)
        out = net(z)
        return out["mean_head"], jnp.clip(out["log_std_head"], LOG_STD_MIN, LOG_STD_MAX)

    def edge_logits(self, z: jax.Array) -> jax.Array:
        """SRICS logits ``[batch..., K (K - 1)]`` of this model's interaction model."""
        return self(z, edge_logits=True)


def make_sparse_models(
    discrete: bool,
    action_size: int,
    *,
    sparsity: Literal["gnn", "srics"],
    hidden: int = 512,
    num_layers: int = 3,
    embed_dim: int = 512,
    head_hidden: int = 512,
    action_in_edges: bool = True,
    action_in_nodes: bool = True,
    interaction_hidden: int | None = None,
    interaction_layers: int | None = None,
    interaction_uses_action: bool = True,
    edge_sample: Literal["probs", "relaxed", "straight_through"] = "probs",
    edge_temperature: float = 0.5,
    dtype: Any = None,
) -> Models:
    """ROCA:sparse (GNN) or ROCA:sparse (SRICS) models, sized as
    :func:`roca_jax.losses.make_models`, usable with every loss of :mod:`roca_jax.losses`."""
    sparse = SparseConfig(sparsity, interaction_hidden, interaction_layers,
                          interaction_uses_action, edge_sample, edge_temperature)
    gnn = dict(hidden=hidden, num_layers=num_layers, sparse=sparse, dtype=dtype)
    return assemble_models(discrete, action_size, gnn, embed_dim, head_hidden, action_in_edges,
                           action_in_nodes,
                           (SparseTransitionModel, SparseRewardModel, SparseValueModel,
                            SparseDiscreteActor, SparseContinuousActor))


# ------------------------------------------------------------------------- SRICS sampling
@dataclasses.dataclass(frozen=True, eq=False)
class _WithEdgeRng:
    """A module whose ``apply`` supplies the ``"edges"`` rng (and forwards everything else)."""

    module: nn.Module
    key: jax.Array

    def apply(self, variables, *args, **kwargs):
        return self.module.apply(variables, *args, rngs={"edges": self.key}, **kwargs)

    def __getattr__(self, name):
        if name in ("module", "key") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.module, name)


def with_edge_rng(models: Models, key: jax.Array) -> Models:
    """``models`` whose four modules draw sampled SRICS edges from ``key`` (one key per model)
    when the losses apply them. Build it inside the jitted update, from that step's key."""
    keys = jax.random.split(key, 4)
    return dataclasses.replace(
        models,
        transition=_WithEdgeRng(models.transition, keys[0]),
        reward=_WithEdgeRng(models.reward, keys[1]),
        value=_WithEdgeRng(models.value, keys[2]),
        actor=_WithEdgeRng(models.actor, keys[3]),
    )


# ------------------------------------------------------------------------------- SRICS KL
def bernoulli_kl(logits: jax.Array, prior: float = 0.05) -> jax.Array:
    """``KL(Bern(p) || Bern(prior))`` per element, ``p = sigmoid(logits)``:
    ``p log(p / prior) + (1 - p) log((1 - p) / (1 - prior))``, with ``log p`` and
    ``log(1 - p)`` from ``log_sigmoid`` (finite for saturated logits)."""
    p = jax.nn.sigmoid(logits)
    log_p, log_q = jax.nn.log_sigmoid(logits), jax.nn.log_sigmoid(-logits)
    return p * (log_p - jnp.log(prior)) + (1.0 - p) * (log_q - jnp.log1p(-prior))


def srics_kl(logits: jax.Array, prior: float = 0.05,
             reduce: Literal["mean", "sum"] = "mean") -> jax.Array:
    """The sparsity term of ROCA:sparse (SRICS): :func:`bernoulli_kl` of edge logits
    ``[batch..., K (K - 1)]`` averaged over everything (``"mean"``), or summed over edges and
    averaged over the batch (``"sum"``). A scalar, to add to a loss."""
    kl = bernoulli_kl(logits, prior)
    return kl.mean() if reduce == "mean" else kl.sum(axis=-1).mean()


def _model_of(module):
    return module.module if isinstance(module, _WithEdgeRng) else module


def _logits(module, params, *args):
    return _model_of(module).apply(params, *args, method="edge_logits")


def srics_kl_terms(models: Models, batch: Transition, *, wm_params: Params | None = None,
                   value_params: Params | None = None, actor_params: Params | None = None,
                   prior: float = 0.05, reduce: Literal["mean", "sum"] = "mean",
                   shared_world_model: bool = True) -> Metrics:
    """The KL term of each given model on ``batch.obs`` (with ``batch.action`` for transition and
    reward): keys ``kl_transition``, ``kl_reward`` (summed over stacked world models when not
    shared), ``kl_value`` (summed over the two critics), ``kl_actor``."""
    out = {}
    z = batch.obs
    if wm_params is not None:
        a = action_vector(models, batch.action)

        def wm_terms(p):
            return (srics_kl(_logits(models.transition, p["transition"], z, a), prior, reduce),
                    srics_kl(_logits(models.reward, p["reward"], z, a), prior, reduce))

        t, r = wm_terms(wm_params) if shared_world_model else jax.tree.map(
            jnp.sum, jax.vmap(wm_terms)(wm_params))
        out.update(kl_transition=t, kl_reward=r)
    if value_params is not None:
        per_critic = jax.vmap(lambda p: srics_kl(_logits(models.value, p, z), prior, reduce))
        out["kl_value"] = jnp.sum(per_critic(value_params))
    if actor_params is not None:
        out["kl_actor"] = srics_kl(_logits(models.actor, actor_params, z), prior, reduce)
    return out


def srics_world_model_loss(wm_params, batch, models, beta_t=1.0, beta_r=1.0,
                           shared_world_model=True, kl_coef=1.0, prior=0.05, kl_reduce="mean"):
    """:func:`roca_jax.losses.world_model_loss` ``+ kl_coef * (KL_T + KL_R)``."""
    loss, metrics = world_model_loss(wm_params, batch, models, beta_t, beta_r, shared_world_model)
    kl = srics_kl_terms(models, batch, wm_params=wm_params, prior=prior, reduce=kl_reduce,
                        shared_world_model=shared_world_model)
    return loss + kl_coef * (kl["kl_transition"] + kl["kl_reward"]), {**metrics, **kl}


def srics_critic_loss(value_params, target_value_params, wm_params, actor_params, log_alpha,
                      batch, key, models, gamma, shared_world_model=True, target_wm_params=None,
                      kl_coef=1.0, prior=0.05, kl_reduce="mean", *, entropy_backup=1.0):
    """:func:`roca_jax.losses.critic_loss` ``+ kl_coef * KL`` of both value models."""
    loss, metrics = critic_loss(value_params, target_value_params, wm_params, actor_params,
                                log_alpha, batch, key, models, gamma, shared_world_model,
                                target_wm_params, entropy_backup=entropy_backup)
    kl = srics_kl_terms(models, batch, value_params=value_params, prior=prior, reduce=kl_reduce)
    return loss + kl_coef * kl["kl_value"], {**metrics, **kl}


def srics_actor_loss(actor_params, value_params, wm_params, log_alpha, batch, key, models, gamma,
                     shared_world_model=True, kl_coef=1.0, prior=0.05, kl_reduce="mean"):
    """:func:`roca_jax.losses.actor_loss` ``+ kl_coef * KL`` of the actor."""
    loss, metrics = actor_loss(actor_params, value_params, wm_params, log_alpha, batch, key,
                               models, gamma, shared_world_model)
    kl = srics_kl_terms(models, batch, actor_params=actor_params, prior=prior, reduce=kl_reduce)
    return loss + kl_coef * kl["kl_actor"], {**metrics, **kl}
