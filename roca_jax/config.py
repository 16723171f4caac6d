"""Training configuration: static fields fix shapes and loop lengths; numbers are pytree leaves.

``TrainConfig`` is a ``flax.struct`` dataclass. Fields marked static (``pytree_node=False``)
decide array shapes, network sizes and loop lengths, so they are fixed for a compiled program.
Every other field is a leaf: ``jax.vmap`` over a config whose leaves carry a leading axis runs a
grid of hyperparameters (learning rates, tau, gamma, target-entropy coefficient, initial
temperature) as one program -- see :func:`stack_configs`.

Observations (``obs_mode``): ``"state"`` reads the environment's ground-truth object vectors
(the paper's ROCA:state); ``"slots"`` renders every environment and reads it through the
frozen pre-trained SLATE (the paper's ROCA). The library default stays ``"state"``; the command
line and the Makefile default to ``"slots"``.

Temperature and entropy target (REFERENCE.md section 4; the paper states neither the initial
temperature nor, for discrete tasks, more than the target's coefficient):

* discrete tasks (Shapes2D): target entropy ``target_entropy_coef x log|A|`` (0.6 in the
  paper's tuned runs), initial alpha 0.005 in the ``paper`` preset (measured, see ``PRESETS``);
* continuous tasks (Object Reaching): target entropy ``target_entropy`` = -dim(A) = -3 (the
  reference's value, SAC's usual heuristic), initial alpha 1.0 -- the authors' continuous
  prototype starts there (the SAC library default), so both presets keep it; and discount
  gamma 0.95, not the paper's 0.99, with which ROCA learned Object Reaching and lost it again
  on every seed (``CONTINUOUS``).

The critics' target (``entropy_backup``): rewards only for the continuous tasks in both
presets (``CONTINUOUS``, measured on Object Reaching) and for the ``paper`` preset's discrete
tasks (``PAPER_DISCRETE``, measured on Navigation5x5); SAC's soft backup (the paper's eq. 2)
for the ``quick`` preset's discrete tasks, whose lower target entropy and temperature keep
Navigation3x3 solved with it (``tests/test_learning.py``).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Literal, get_args

import jax
import jax.numpy as jnp
from flax import struct

import envs
from roca_jax import slate
from roca_jax.fields import check_types, static

#: Observation encoders the trainer knows. ``"pixels"``: the raw uint8 frames themselves, for
#: the variants whose encoder is trained online (``sac_cnn``, ``roca_cswm``).
ObsMode = Literal["state", "slots", "pixels"]
OBS_MODES: tuple[str, ...] = get_args(ObsMode)

#: The paper's agent and its comparison systems (``--algo``): name -> one-line description.
#: Each is a configuration of the one training loop (``roca_jax.trainer``), except ``ocrl``,
#: which is PPO (``roca_jax.ppo``, dispatched by the command line).
ALGOS: dict[str, str] = {
    "roca": "ROCA: SAC with a GNN world-model critic Q = R + gamma V(z + dz) (the default)",
    "roca_no_tuning": "ROCA with the target entropy 0.98 x log|A| instead of the tuned "
                      "coefficient",
    "roca_no_action_edge": "ROCA whose transition and reward edge models get no action",
    "roca_no_action_node": "ROCA whose transition and reward node models get no action",
    "sac_cnn": "SAC on pixels: a DQN CNN trained end to end by the critic loss, MLP actor "
               "and critic",
    "sac_slate": "SAC on the mean of the frozen slots: MLP actor and MLP critic Q(z, a)",
    "sac_wm_slate": "monolithic ROCA: the mean of the slots, MLP world model in the critic",
    "sac_gnn_slate": "ROCA without the world model: GNN actor, GNN critic Q(z, a)",
    "roca_cswm": "ROCA on a C-SWM encoder trained online by the contrastive world-model loss",
    "roca_slate_online": "ROCA with SLATE fine-tuned online on replay frames",
    "roca_sparse_gnn": "ROCA whose GNN messages are scaled by per-object interaction "
                       "weights (Interaction_GNN)",
    "roca_sparse_srics": "ROCA whose GNN messages are scaled by Bernoulli edge weights with "
                         "a KL sparsity prior (SRICS)",
    "ocrl": "OCRL: PPO with transformer pooling over the frozen slots",
}

#: ALGOs listed in :data:`ALGOS` whose wiring is not finished: ``validate`` refuses them.
ALGOS_NOT_WIRED: dict[str, str] = {}

#: ALGOs whose observations are raw frames with an encoder trained online (``obs_mode``
#: ``"pixels"``: the replay buffer holds the uint8 frames).
PIXEL_ALGOS = ("sac_cnn", "roca_cswm")

#: ALGOs whose critic can take the continue predictor (``continue_model=True``): ROCA's GNN
#: world model trained by :func:`roca_jax.losses.world_model_loss`.
CONTINUE_MODEL_ALGOS = ("roca", "roca_no_tuning", "roca_no_action_edge", "roca_no_action_node",
                        "roca_slate_online")

#: Fields an ALGO fixes: ``validate`` sets them where the config holds the field's default and
#: refuses a different value.
ALGO_FIXED: dict[str, dict] = {
    "roca_no_tuning": dict(target_entropy_coef=0.98),
    "roca_no_action_edge": dict(action_in_edges=False),
    "roca_no_action_node": dict(action_in_nodes=False),
    "sac_cnn": dict(obs_mode="pixels"),
    "roca_cswm": dict(obs_mode="pixels", shared_world_model=True),
    # SLATE from the frozen checkpoint, trained further on the replay buffer's frames.
    "roca_slate_online": dict(obs_mode="slots", store_frames=True),
}

#: Defaults an ALGO brings to :func:`make_config` (a preset layer: overrides still win).
ALGO_DEFAULTS: dict[str, dict] = {
    "roca_cswm": dict(batch_size=256),  # the paper's C-SWM batch
}

#: Per-task defaults of an ALGO, on top of :data:`ALGO_DEFAULTS`: ROCA-CSWM's slot count is
#: the paper's C-SWM ``num_slots`` (its appendix "ROCA-CSWM": 5 on the 5x5 grids, 8 on
#: Navigation10x10, 6 on Object Reaching), not the task's SLATE slot count; its slot size is
#: SLATE's ("the same as the Slot Dim."), which the task preset already sets.
ALGO_TASK_DEFAULTS: dict[tuple[str, str], dict] = {
    **{("roca_cswm", task): dict(num_slots=5) for task in (
        "Navigation5x5", "PushingNoAgent5x5", "Navigation5x5MultiShape",
        "Navigation5x5MultiColor")},
    ("roca_cswm", "Navigation10x10"): dict(num_slots=8),
    ("roca_cswm", "ObjectReaching"): dict(num_slots=6),
    ("roca_cswm", "ObjectReachingBGYR"): dict(num_slots=6),
}


def _same(have, want) -> bool:
    """``have == want`` for a static value, or (all close) for a possibly stacked number."""
    if isinstance(want, bool | str):
        return have == want
    return bool(jnp.allclose(jnp.asarray(have, jnp.float32), jnp.float32(want)))


def _span(value) -> tuple[float, float]:
    """``(min, max)`` of a vmappable number: a scalar, or the stacked values of a sweep."""
    values = jnp.asarray(value)
    return float(jnp.min(values)), float(jnp.max(values))


@struct.dataclass
class TrainConfig:
    # ---------------------------------------------------------------- static
    task: str = static("Navigation5x5")
    #: Which agent (:data:`ALGOS`); every one but ``ocrl`` is a configuration of this trainer.
    algo: str = static("roca")
    #: "state": ground-truth object vectors (ROCA:state); "slots": frozen SLATE from pixels;
    #: "pixels": raw uint8 frames, for the ALGOs whose encoder trains online (PIXEL_ALGOS).
    obs_mode: ObsMode = static("state")
    #: Slots mode: the SLATE sizes this config expects (the reference's table, section 3, in
    #: the presets); a checkpoint of other sizes is refused. 0 accepts the checkpoint's.
    num_slots: int = static(0)
    slot_size: int = static(0)
    #: Slots mode: the SLATE preset ("paper" or "quick") the command line pre-trains when no
    #: checkpoint for the task exists yet.
    slate_preset: str = static("paper")
    #: Slots mode: slot-attention iterations of the frozen SLATE when it starts from the
    #: previous step's slots (``SlateConfig.preinit_iterations``); 0 keeps the encoder's own
    #: setting (its ``num_iterations`` unless it says otherwise).
    slate_preinit_iterations: int = static(0)
    #: Slots mode: the arithmetic of the frozen SLATE's convolutions when it encodes frames
    #: ("float32" or "bfloat16"; its parameters stay float32); "" keeps the encoder's own
    #: ``conv_dtype``. bfloat16 trades a little precision of the slots for speed on GPUs.
    slate_conv_dtype: str = static("")
    #: Slots mode: how many new episodes' first frames a training step encodes per call of
    #: SLATE (``Trainer.first_slots``); more resets in one step take more calls. A step with
    #: no reset encodes only the finished step's ``num_envs`` frames.
    reset_encode_rows: int = static(4)
    #: Also keep the raw uint8 frames of ``obs`` and ``next_obs`` in the replay buffer (for
    #: variants that train an encoder online); off by default (12 KB per 64x64 frame).
    store_frames: bool = static(False)
    #: Storage precision of the observation vectors (slots or object states) in the replay
    #: buffer: "bfloat16" halves it (Object Reaching's paper buffer of 1M transitions x 2 x 10
    #: slots x 192 is 15.4 GB per seed in float32); sampled batches are widened back to
    #: float32. Raw uint8 frames are stored as they are.
    replay_dtype: Literal["float32", "bfloat16"] = static("float32")
    num_envs: int = static(16)
    total_steps: int = static(1_000_000)  # environment steps, all parallel envs together
    prefill_steps: int = static(5_000)  # uniform-random-policy transitions before learning
    buffer_size: int = static(1_000_000)
    batch_size: int = static(128)
    updates_per_step: int = static(1)  # updates per vectorised environment step
    eval_every: int = static(10_000)  # environment steps between evaluations
    eval_episodes: int = static(30)
    #: Object Reaching only: episodes of the greedy policy per evaluation with distractor
    #: colours never seen in training (``evaluation.unseen_distractor_colors``); 0: none.
    unseen_eval_episodes: int = static(100)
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
    #: True: a step cut by the time limit (truncated, not terminated) is stored with
    #: ``terminated=0``, so its target bootstraps from the final observation. False: it is
    #: stored as terminal, as SAC codes that store ``done = terminated or truncated`` do. The
    #: paper does not say which it used; False bounds what living on is worth to a policy
    #: whose entropy bonus outweighs the step reward (experiments/results/NOTES.md).
    bootstrap_truncation: bool = static(True)
    #: True: the world model has the continue predictor of the paper's appendix ("Continue
    #: Predictor", one of its MLP heads; not in the main text's eq. 9 or 10), and the critic is
    #: Q = R + gamma c(z, a) V(z + dz), c trained by binary cross-entropy against 1 - d
    #: (``beta_continue``). False (default): eq. 9 as written. ROCA's GNN algos only.
    continue_model: bool = static(False)
    # ------------------------------------------------------------- vmappable
    gamma: float = 0.99
    tau: float = 0.005
    lr_actor: float = 3e-4
    lr_value: float = 3e-4
    lr_world_model: float = 3e-4
    lr_alpha: float = 3e-4
    #: Discrete target entropy = coefficient x log|A| (0.6 in the paper's tuned runs).
    target_entropy_coef: float = 0.6
    #: Continuous target entropy: -dim(A), i.e. -3 for Object Reaching (the reference's
    #: value). Unused by discrete tasks.
    target_entropy: float = -3.0
    #: Initial temperature: not stated by the paper. The authors' discrete SAC code uses 0.1,
    #: their continuous prototype 1.0; each preset records its choice (``PRESETS``,
    #: ``task_preset``).
    init_alpha: float = 0.1
    #: Weight of the entropy bonus in the critic's target, ``y = r + gamma (1 - d) [Q' -
    #: w alpha log pi']``: 1 is SAC's soft backup (the paper's eq. 2); 0 backs up rewards only
    #: ("backup_entropy=False" in some SAC codes), so finishing an episode early no longer
    #: forfeits the future entropy bonus (experiments/results/NOTES.md, "Session 26"). The
    #: actor and temperature losses keep the entropy either way. Vmappable.
    entropy_backup: float = 1.0
    beta_transition: float = 1.0
    beta_reward: float = 1.0
    #: Weight of the continue predictor's cross-entropy in J_WM (``continue_model=True``).
    beta_continue: float = 1.0
    #: ROCA-CSWM: the contrastive hinge's margin and weight (the paper's 0.025 and 1; its
    #: margin grid was 5, 1, 0.5, 0.025, 0.01). Vmappable, so a margin sweep is one program.
    cswm_margin: float = 0.025
    beta_contrastive: float = 1.0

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
        """Evaluation intervals after the prefill: enough to cover ``total_steps``."""
        return max(1, -(-(self.steps_per_env - self.prefill_iters) // self.iters_per_eval))

    @property
    def run_steps(self) -> int:
        """Environment steps per seed the run takes: the prefill (whole vectorised steps),
        then ``num_evals`` whole evaluation intervals. Every interval is one compiled chunk
        of the same length, so this is ``total_steps`` rounded up to whole intervals (by
        less than one ``eval_every``)."""
        return (self.prefill_iters + self.num_evals * self.iters_per_eval) * self.num_envs

    def validate(self, discrete: bool = True) -> TrainConfig:
        """Raise ``ValueError`` naming the bad field for configurations that contradict
        themselves; called before anything is compiled. Returns the config with the fields
        its ``algo`` fixes (:data:`ALGO_FIXED`) set where they held their defaults."""
        check_types(self)
        self = self._apply_algo()
        positive = ["num_envs", "total_steps", "buffer_size", "batch_size", "updates_per_step",
                    "eval_every", "eval_episodes", "hidden", "num_layers", "embed_dim",
                    "head_hidden", "reset_encode_rows"]
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        ppo = self.algo == "ocrl"  # PPO: no replay buffer, prefill or SAC updates
        if not ppo and self.prefill_steps < self.batch_size:
            raise ValueError(
                f"batch_size={self.batch_size} is larger than prefill_steps="
                f"{self.prefill_steps}: the first update would sample more transitions than "
                "the buffer holds"
            )
        if not ppo and self.buffer_size < self.prefill_steps:
            raise ValueError(
                f"buffer_size={self.buffer_size} cannot hold prefill_steps={self.prefill_steps}"
            )
        if not ppo and self.num_envs > self.buffer_size:
            raise ValueError(f"num_envs={self.num_envs} exceeds buffer_size={self.buffer_size}")
        if not ppo and self.steps_per_env <= self.prefill_iters:
            raise ValueError(
                f"total_steps={self.total_steps} leaves no learning after prefill_steps="
                f"{self.prefill_steps} with num_envs={self.num_envs}"
            )
        if not (self.action_in_edges or self.action_in_nodes) and self.algo != "ocrl":
            raise ValueError("action_in_edges=False and action_in_nodes=False: no model would "
                             "see the action, so Q(z, a) could not depend on it; keep at "
                             "least one")
        for name in ("num_slots", "slot_size", "unseen_eval_episodes",
                     "slate_preinit_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name}={value!r} must be a non-negative integer")
        if self.slate_conv_dtype not in ("", "float32", "bfloat16"):
            raise ValueError(f"slate_conv_dtype={self.slate_conv_dtype!r} is not one of '' "
                             "(the encoder's own), 'float32', 'bfloat16'")
        if self.slate_preset not in slate.PRESETS:
            raise ValueError(f"slate_preset={self.slate_preset!r} is not one of "
                             f"{', '.join(map(repr, slate.PRESETS))}")
        for name in ("gamma", "tau"):
            low, high = _span(getattr(self, name))
            if not (0.0 < low and high <= 1.0):
                raise ValueError(f"{name}={getattr(self, name)!r} must lie in (0, 1]")
        if _span(self.init_alpha)[0] <= 0:
            raise ValueError(f"init_alpha={self.init_alpha!r} must be positive")
        low, high = _span(self.entropy_backup)
        if not (low >= 0.0 and high <= 1.0):
            raise ValueError(f"entropy_backup={self.entropy_backup!r} must lie in [0, 1] "
                             "(1: SAC's soft backup, 0: rewards only)")
        return self

    def _apply_algo(self) -> TrainConfig:
        if self.algo not in ALGOS:
            raise ValueError(f"algo={self.algo!r} is not one of "
                             f"{', '.join(map(repr, ALGOS))}")
        if self.algo in ALGOS_NOT_WIRED:
            raise ValueError(f"algo={self.algo!r} is not wired yet: "
                             f"{ALGOS_NOT_WIRED[self.algo]}")
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        fixes = {}
        for name, want in ALGO_FIXED.get(self.algo, {}).items():
            have = getattr(self, name)
            if _same(have, want):
                continue
            if not _same(have, defaults[name]):
                raise ValueError(f"algo={self.algo!r} needs {name}={want!r}, got "
                                 f"{name}={have!r}")
            fixes[name] = want
        if self.algo not in PIXEL_ALGOS and self.obs_mode == "pixels":
            raise ValueError(f"obs_mode='pixels' (raw frames) is only for the ALGOs with an "
                             f"encoder trained online ({', '.join(PIXEL_ALGOS)}); algo="
                             f"{self.algo!r} reads 'state' or 'slots'")
        out = self.replace(**fixes) if fixes else self
        if out.continue_model and out.algo not in CONTINUE_MODEL_ALGOS:
            raise ValueError(f"continue_model=True is for the ALGOs with ROCA's GNN world "
                             f"model ({', '.join(CONTINUE_MODEL_ALGOS)}); algo={out.algo!r} "
                             "has none")
        if out.obs_mode == "pixels" and out.store_frames:
            raise ValueError("store_frames=True with obs_mode='pixels': the buffer already "
                             "holds the frames as the observations")
        return out

    def to_json(self) -> str:
        def plain(v):
            return jax.tree.map(lambda x: x.tolist() if hasattr(x, "tolist") else x, v)
        return json.dumps({f.name: plain(getattr(self, f.name))
                           for f in dataclasses.fields(self)}, indent=2)

    @classmethod
    def from_json(cls, text: str) -> TrainConfig:
        data = json.loads(text)
        check_field_names(data)
        return cls(**data)


def check_field_names(names) -> None:
    """Raise ``ValueError`` naming every one of ``names`` that is no :class:`TrainConfig`
    field, with the known fields."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(names) - known)
    if unknown:
        raise ValueError(f"unknown config fields {unknown}; known: {sorted(known)}")


def stack_configs(configs: list):
    """One config whose numeric leaves carry a leading axis, for ``jax.vmap`` over seeds
    (any ``flax.struct`` config: ``TrainConfig``, ``SlateConfig``).

    Static fields must agree (they fix the compiled program)."""
    first = configs[0]
    for c in configs[1:]:
        for f in dataclasses.fields(type(first)):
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


#: The tasks of the paper (and Navigation3x3, the CPU learning-test task): action space
#: (REFERENCE.md sections 1-2) and which SLATE sizes their slots have (section 3, per preset
#: in ``roca_jax.slate``). ``make_config`` builds each task's preset from this table.
TASKS: dict[str, dict] = {
    "Navigation5x5": dict(action_space="discrete", action_size=16),
    "PushingNoAgent5x5": dict(action_space="discrete", action_size=16),
    "Navigation10x10": dict(action_space="discrete", action_size=28),
    "Navigation5x5MultiShape": dict(action_space="discrete", action_size=16),
    "Navigation5x5MultiColor": dict(action_space="discrete", action_size=16),
    "ObjectReaching": dict(action_space="continuous", action_size=3),
    "ObjectReachingBGYR": dict(action_space="continuous", action_size=3),
    "Navigation3x3": dict(action_space="discrete", action_size=4),
}

#: The ``quick`` preset from rendered frames (``obs_mode`` ``slots`` or ``pixels``): rendering
#: and encoding every step cost a 2-core CPU more than the update itself (Navigation5x5 from
#: slots: 14 environment steps/s against 42 from object vectors, measured), so the run is
#: shorter, to finish in minutes. It exercises the whole pipeline from pixels; it is not long
#: enough to learn a 5x5 task there (ROCA:state's quick run is the CPU learning check).
QUICK_FROM_FRAMES = dict(total_steps=8_000, eval_every=2_000)

#: Per-task refinements of a preset, applied on top of it and of :func:`task_preset`.
TASK_PRESETS: dict[tuple[str, str], dict] = {
    # Four updates per vectorised step (a replay ratio of 1/2 with 8 envs) at the paper's
    # learning rates: with lr 1e-3 and one update the Q gaps of 0.01-0.02 between moves were
    # learned on some seeds only, and unlearned again on others.
    ("quick", "Navigation3x3"): dict(updates_per_step=4, total_steps=20_000, eval_every=2_000),
    # The distribution-shift experiment reports convergence within 400k steps (the paper).
    ("paper", "Navigation5x5MultiShape"): dict(total_steps=400_000),
    ("paper", "Navigation5x5MultiColor"): dict(total_steps=400_000),
}


def task_preset(task: str, preset: str) -> dict:
    """What a preset sets for ``task`` beyond :data:`PRESETS`: the slot count and size of
    the task's SLATE of the same preset (``roca_jax.slate.make_slate_config``), the SLATE
    preset to pre-train, for continuous actions the entropy target -dim(A), the initial
    temperature 1.0 (the authors' continuous prototype; REFERENCE.md section 4), the
    rewards-only backup and gamma 0.95 (:data:`CONTINUOUS`), and for the ``paper`` preset's
    discrete tasks :data:`PAPER_DISCRETE`."""
    out: dict = {}
    try:
        sizes = slate.make_slate_config(task, preset)
    except ValueError:  # a task without SLATE sizes: slots mode takes the checkpoint's
        sizes = None
    if sizes is not None:
        out.update(num_slots=sizes.num_slots, slot_size=sizes.slot_size, slate_preset=preset)
    facts = TASKS.get(task)
    if facts is not None and facts["action_space"] == "continuous":
        out.update(target_entropy=-float(facts["action_size"]), **CONTINUOUS)
    elif facts is not None and preset == "paper":
        out.update(PAPER_DISCRETE)
    return out


#: What the ``paper`` preset sets for the discrete tasks beyond :data:`PRESETS`: the critics'
#: target backs up rewards only (``entropy_backup=0``), a departure from the paper's eq. 2
#: (SAC's soft backup). With the soft backup and the paper's target entropy (0.6 log 16),
#: ROCA:state solves Navigation5x5 by 95k steps and unlearns it from 105k on every seed: once
#: ``alpha x H`` passes the 0.01 step cost, finishing an episode forfeits more entropy bonus
#: than the goal pays. Backing up rewards only, the same three seeds are solved at 175k-205k
#: (success 1.00 on each; experiments/results/navigation5x5_state_entropy_backup0_h100_200k,
#: NOTES "Session 29 on the GPU"). The actor and temperature losses keep the entropy, so
#: exploration is the paper's. ``--set entropy_backup=1`` restores eq. 2.
PAPER_DISCRETE = dict(entropy_backup=0.0)

#: What both presets set for the continuous tasks (Object Reaching): the initial temperature
#: of the authors' continuous prototype, and the critics' target backs up rewards only, as
#: for the paper's discrete tasks. With eq. 2 and alpha starting at 1, the soft value of
#: living on (about alpha x entropy per step over a 100-step episode: the critic valued the
#: start at 17 after 25k steps) dwarfs the target's reward of 1, and touching any cube ends
#: the episode: ROCA:state learned to touch nothing (greedy success 0.00 at every evaluation
#: from 25k to 125k steps, sampled training return 0.19 -> 0.00). Backing up rewards only,
#: the same run reached greedy success 0.97 by 100k steps (quick preset on the CPU,
#: experiments/results/object_reaching_state_entropy_backup_quick_cpu, NOTES "Session 33").
#:
#: The discount is 0.95, a departure from the paper's 0.99 (REFERENCE.md section 4). At 0.99
#: ROCA learns Object Reaching and loses it again and again: from pixels, three seeds at the
#: paper preset averaged 0.82-0.90 over 250k-340k and then had 2, 5 and 10 of 71 evaluations
#: from 300k below 0.2, their critics valuing the start at about 0.9 while the greedy policy
#: wandered to the 100-step limit (final greedy success 0.47 +- 0.40). At 0.95 the same three
#: seeds and code held it: 66, 67 and 68 of 71 evaluations from 300k at 0.9 or above, one
#: below 0.5 in all, final greedy success 1.00 on each and unseen distractor colours 0.88 +-
#: 0.05 (the paper's 0.975 +- 0.005 and 0.850 +- 0.005; experiments/results/
#: object_reaching_pixels_paper_1M/gamma0.95 against float32_heads, NOTES "Session 49 (GPU)").
#: The quick preset on the CPU agrees (3 vmapped seeds an arm; evaluations below 0.5 from
#: 150k, of 57: 12 at 0.99, 0 at 0.98, 1 at 0.97, 0 at 0.95;
#: experiments/results/object_reaching_state_quick_cpu_3seeds_gamma).
#: ``--set gamma=0.99`` restores the paper's value.
CONTINUOUS = dict(init_alpha=1.0, entropy_backup=0.0, gamma=0.95)


def make_config(task: str, preset: str = "paper", **overrides) -> TrainConfig:
    """The preset's config for ``task`` (case and ``_`` ignored), then ``overrides``.

    Layers, later ones winning: :data:`PRESETS` ``[preset]``, :func:`task_preset`,
    :data:`QUICK_FROM_FRAMES` (``quick`` with observations from frames),
    :data:`TASK_PRESETS` ``[(preset, task)]``, the ALGO's :data:`ALGO_DEFAULTS`,
    :data:`ALGO_TASK_DEFAULTS` ``[(algo, task)]`` and :data:`ALGO_FIXED`
    (``overrides["algo"]``, default ``roca``), ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    task = envs.resolve_name(task)
    check_field_names(overrides)
    algo = overrides.get("algo", "roca")
    by_algo = {**ALGO_DEFAULTS.get(algo, {}), **ALGO_TASK_DEFAULTS.get((algo, task), {}),
               **ALGO_FIXED.get(algo, {})}
    from_frames = {**by_algo, **overrides}.get("obs_mode", "state") != "state"
    by_task = {**task_preset(task, preset),
               **(QUICK_FROM_FRAMES if preset == "quick" and from_frames else {}),
               **TASK_PRESETS.get((preset, task), {})}
    return TrainConfig(task=task, **{**PRESETS[preset], **by_task, **by_algo, **overrides})
