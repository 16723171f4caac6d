"""Training configuration: static fields fix shapes and loop lengths; numbers are pytree leaves.

``TrainConfig`` is a ``flax.struct`` dataclass. Fields marked static (``pytree_node=False``)
decide array shapes, network sizes and loop lengths, so they are fixed for a compiled program.
Every other field is a leaf: ``jax.vmap`` over a config whose leaves carry a leading axis runs a
grid of hyperparameters (learning rates, tau, gamma, target-entropy coefficient, initial
temperature) as one program -- see :func:`stack_configs`.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

import envs


def static(default):
    return struct.field(pytree_node=False, default=default)


@struct.dataclass
class TrainConfig:
    # ---------------------------------------------------------------- static
    task: str = static("Navigation5x5")
    obs_mode: Literal["state"] = static("state")
    num_envs: int = static(16)
    total_steps: int = static(1_000_000)  # environment steps, all parallel envs together
    prefill_steps: int = static(5_000)  # uniform-random-policy transitions before learning
    buffer_size: int = static(1_000_000)
    batch_size: int = static(128)
    updates_per_step: int = static(1)  # updates per vectorised environment step
    eval_every: int = static(10_000)  # environment steps between evaluations
    eval_episodes: int = static(30)
    hidden: int = static(512)
    num_layers: int = static(3)
    embed_dim: int = static(512)
    head_hidden: int = static(512)
    action_in_edges: bool = static(True)
    action_in_nodes: bool = static(True)
    #: True: one world model for both critics (the paper's text); False: the authors'
    #: prototype, each critic with its own world model and a Polyak target of it.
    shared_world_model: bool = static(True)
    #: Matmul precision of every network ("float32" or "bfloat16"; params stay float32).
    compute_dtype: Literal["float32", "bfloat16"] = static("float32")
    # ------------------------------------------------------------- vmappable
    gamma: float = 0.99
    tau: float = 0.005
    lr_actor: float = 3e-4
    lr_value: float = 3e-4
    lr_world_model: float = 3e-4
    lr_alpha: float = 3e-4
    #: Discrete target entropy = coefficient x log|A| (0.6 in the paper's tuned runs).
    target_entropy_coef: float = 0.6
    #: Continuous target entropy (-3 for Object Reaching).
    target_entropy: float = -3.0
    #: Initial temperature: not stated by the paper; the authors' discrete SAC code uses 0.1.
    init_alpha: float = 0.1
    beta_transition: float = 1.0
    beta_reward: float = 1.0

    # ------------------------------------------------------------ derived
    @property
    def steps_per_env(self) -> int:
        return self.total_steps // self.num_envs

    @property
    def prefill_iters(self) -> int:
        return -(-self.prefill_steps // self.num_envs)

    @property
    def iters_per_eval(self) -> int:
        return max(1, self.eval_every // self.num_envs)

    @property
    def num_evals(self) -> int:
        return max(1, (self.steps_per_env - self.prefill_iters) // self.iters_per_eval)

    def validate(self, discrete: bool = True) -> TrainConfig:
        """Raise ``ValueError`` naming the bad field for configurations that contradict
        themselves; called before anything is compiled."""
        positive = ["num_envs", "total_steps", "buffer_size", "batch_size", "updates_per_step",
                    "eval_every", "eval_episodes", "hidden", "num_layers", "embed_dim",
                    "head_hidden"]
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        if self.prefill_steps < self.batch_size:
            raise ValueError(
                f"batch_size={self.batch_size} is larger than prefill_steps="
                f"{self.prefill_steps}: the first update would sample more transitions than "
                "the buffer holds"
            )
        if self.buffer_size < self.prefill_steps:
            raise ValueError(
                f"buffer_size={self.buffer_size} cannot hold prefill_steps={self.prefill_steps}"
            )
        if self.num_envs > self.buffer_size:
            raise ValueError(f"num_envs={self.num_envs} exceeds buffer_size={self.buffer_size}")
        if self.steps_per_env <= self.prefill_iters:
            raise ValueError(
                f"total_steps={self.total_steps} leaves no learning after prefill_steps="
                f"{self.prefill_steps} with num_envs={self.num_envs}"
            )
        if self.compute_dtype not in ("float32", "bfloat16"):
            raise ValueError(
                f"compute_dtype={self.compute_dtype!r} is not one of 'float32', 'bfloat16'"
            )
        if self.obs_mode not in ("state",):
            raise ValueError(f"obs_mode={self.obs_mode!r} is not one of 'state'")
        for name in ("gamma", "tau"):
            value = float(jnp.max(jnp.asarray(getattr(self, name))))
            low = float(jnp.min(jnp.asarray(getattr(self, name))))
            if not (0.0 < low and value <= 1.0):
                raise ValueError(f"{name}={getattr(self, name)!r} must lie in (0, 1]")
        if float(jnp.min(jnp.asarray(self.init_alpha))) <= 0:
            raise ValueError(f"init_alpha={self.init_alpha!r} must be positive")
        return self

    def to_json(self) -> str:
        def plain(v):
            return jax.tree.map(lambda x: x.tolist() if hasattr(x, "tolist") else x, v)
        return json.dumps({f.name: plain(getattr(self, f.name))
                           for f in dataclasses.fields(self)}, indent=2)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config fields {unknown}; known: {sorted(known)}")
        return cls(**data)


def stack_configs(configs: list[TrainConfig]) -> TrainConfig:
    """One config whose numeric leaves carry a leading axis, for ``jax.vmap`` over seeds.

    Static fields must agree (they fix the compiled program)."""
    first = configs[0]
    for c in configs[1:]:
        for f in dataclasses.fields(TrainConfig):
            if not f.metadata.get("pytree_node", True) and getattr(c, f.name) != getattr(
                first, f.name
            ):
                raise ValueError(
                    f"static field {f.name} differs between configs ({getattr(first, f.name)!r} "
                    f"vs {getattr(c, f.name)!r}); only numeric fields can vary across seeds"
                )
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]),
                        *configs)


#: Presets. ``paper``: the paper's hyperparameters (REFERENCE.md section 4). ``quick``: small
#: networks that learn the small tasks on a 2-core CPU in minutes.
PRESETS: dict[str, dict] = {
    # The paper does not state the initial temperature (the authors' discrete SAC code: 0.1).
    # Measured on Navigation5x5 (experiments/results/NOTES.md): starting at 0.1, the entropy
    # bonus (alpha x entropy, about 0.27 per step at first) dwarfs the -0.01 step reward and
    # the greedy return stays below 2 for 300k steps; starting at 0.005 all three seeds
    # solve the task by 95k steps.
    "paper": dict(init_alpha=0.005),
    "quick": dict(
        num_envs=8,
        prefill_steps=500,
        buffer_size=50_000,
        batch_size=64,
        hidden=64,
        num_layers=2,
        embed_dim=64,
        head_hidden=64,
        # One update per vectorised step keeps a 5x5 task's run within 15 minutes on a 2-core
        # CPU (an update there costs about 0.18 s: the all-actions target runs the world model
        # for 16 actions x 20 edges per sample). Navigation3x3 overrides this below.
        total_steps=30_000,
        eval_every=3_000,
        # With 4-16 actions and a -0.01 step reward, the paper's 0.6 x log|A| entropy target
        # and alpha 0.1 make the entropy bonus worth more than finishing an episode: the greedy
        # policy learns Navigation3x3 by 2.5k steps, then unlearns it by 10k (measured). A
        # lower target and a small initial alpha keep it solved.
        target_entropy_coef=0.3,
        init_alpha=0.01,
    ),
}


#: Per-task refinements of a preset, applied on top of it.
TASK_PRESETS: dict[tuple[str, str], dict] = {
    # Four updates per vectorised step (a replay ratio of 1/2 with 8 envs) at the paper's
    # learning rates: with lr 1e-3 and one update the Q gaps of 0.01-0.02 between moves were
    # learned on some seeds only, and unlearned again on others.
    ("quick", "Navigation3x3"): dict(updates_per_step=4, total_steps=20_000, eval_every=2_000),
}


def make_config(task: str, preset: str = "paper", **overrides) -> TrainConfig:
    """The preset's config for ``task`` (case and ``_`` ignored), then ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    task = envs.resolve_name(task)
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown config fields {unknown}; known: {sorted(fields)}")
    by_task = TASK_PRESETS.get((preset, task), {})
    return TrainConfig(task=task, **{**PRESETS[preset], **by_task, **overrides})
