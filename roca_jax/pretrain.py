"""``python -m roca_jax.pretrain``: pre-train SLATE on random-policy frames of a task.

    python -m roca_jax.pretrain --task navigation5x5 [--preset paper|quick] [--steps N]
        [--run-dir D] [--resume] [--set field=value] [--stop-after N] [--time-limit S]
        [--seeds N] [--sweep field=v1,v2]

Data: ``num_frames`` training and ``val_frames`` held-out frames of the uniform random policy
(independent environments), collected once into ``--data-root`` (default ``data/slate``) and
reused (:mod:`roca_jax.slate_data`).

The run folder (``--run-dir``, default ``checkpoints/slate/<Task>``) receives ``config.json``,
``metrics.jsonl`` (``"kind": "train"`` rows every ``log_every`` steps, ``"val"`` rows every
``eval_every`` steps: dVAE reconstruction MSE, token cross-entropy, FG-ARI and slot
stability under slot pre-initialisation on the held-out frames, see :func:`evaluate`), orbax
checkpoints of the whole training state under ``checkpoints/`` (every ``checkpoint_every``
steps, the newest two), the newest parameters alone under ``params/`` (what the encoder
loads), and at the end ``summary.json`` and ``curves.png``. ``--resume``
continues from the newest checkpoint with the run's saved config and gives the numbers of a
run that was never interrupted. :func:`find_checkpoint` finds a run folder by task name
(``pretrained/slate/<Task>`` first, then ``checkpoints/slate/<Task>``).

Batches: epoch ``e`` visits the training frames in a permutation seeded by ``(seed, e)``; step
``s`` takes the ``s``-th slice of ``batch_size`` frames of it, so batches and random keys
(``fold_in(key(seed), s)``) depend only on the step number.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import envs
from roca_jax.checkpoint import Checkpointer
from roca_jax.cli import (
    add_nondeterministic_argument,
    claim_run_dir,
    default_preset,
    host_cpu,
    parse_overrides,
    parse_sweep,
    read_run_config,
    request_gpu_determinism,
    sweep_members,
)
from roca_jax.config import stack_configs
from roca_jax.fg_ari import fg_ari, object_binding, ocrl_ari, slot_stability, touching_pairs
from roca_jax.run_log import save_figure
from roca_jax.slate import (
    PRESETS,
    Slate,
    SlateConfig,
    attention_labels,
    attention_maps,
    init_params,
    make_model,
    make_slate_config,
    preprocess,
)
from roca_jax.slate_data import DataError, FrameData, load_or_collect
from roca_jax.slate_losses import (
    global_inf_norm,
    gumbel_temperature,
    learning_rates,
    make_optimizer,
    slate_loss,
)

CHECKPOINT_ROOT = os.path.join("checkpoints", "slate")
PRETRAINED_ROOT = os.path.join("pretrained", "slate")
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: What a run writes into its folder (and ``--overwrite`` removes).
RUN_FILES = ("config.json", "metrics.jsonl", "checkpoints", "params", "summary.json",
             "curves.png", "members")


@struct.dataclass
class PretrainState:
    params: Any
    opt_state: Any
    step: jax.Array  # int32 (), optimizer steps taken


# ------------------------------------------------------------------ locating checkpoints
def run_name(task: str, preset: str | None = None) -> str:
    """Folder name of ``task``'s SLATE of ``preset``: ``<Task>`` for the paper's sizes (and
    for ``None``), ``<Task>-<preset>`` otherwise (e.g. ``Navigation5x5-quick``), so that the
    small CPU encoder and the paper's never take each other's place."""
    name = envs.resolve_name(task)
    return name if preset in (None, "paper") else f"{name}-{preset}"


def default_run_dir(task: str, preset: str | None = None) -> str:
    return os.path.join(CHECKPOINT_ROOT, run_name(task, preset))


def _has_params(run_dir: str) -> bool:
    params = os.path.join(run_dir, "params")
    return (os.path.isfile(os.path.join(run_dir, "config.json")) and os.path.isdir(params)
            and any(name.isdigit() for name in os.listdir(params)))


def _preset_of(run_dir: str) -> str | None:
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            return json.load(f).get("preset")
    except (OSError, ValueError, AttributeError):
        return None


def checkpoint_candidates(task: str, preset: str | None = None) -> list[str]:
    """Where :func:`find_checkpoint` looks, in order."""
    name = run_name(task, preset)
    places = []
    for base in (os.getcwd(), REPO_ROOT):
        for root in (PRETRAINED_ROOT, CHECKPOINT_ROOT):
            path = os.path.abspath(os.path.join(base, root, name))
            if path not in places:
                places.append(path)
    return places


def find_checkpoint(task: str, preset: str | None = None) -> str:
    """The run folder of the pre-trained SLATE for ``task``: the committed one under
    ``pretrained/slate/<Task>`` if present, else ``checkpoints/slate/<Task>`` (relative to the
    current directory, then to the repository). With ``preset`` other than ``"paper"`` the
    folders are ``<Task>-<preset>`` (:func:`run_name`); with any ``preset``, a folder whose
    ``config.json`` records another preset is passed over. Only finished runs count (those
    with ``summary.json``): an interrupted pre-training is resumed, not used; pass its folder
    explicitly (``--slate-run-dir``) to use it anyway. Raises ``FileNotFoundError`` listing
    every place it looked."""
    places = checkpoint_candidates(task, preset)
    for path in places:
        finished = os.path.isfile(os.path.join(path, "summary.json"))
        if _has_params(path) and finished and (preset is None or _preset_of(path) == preset):
            return path
    which = "" if preset is None else f" of the '{preset}' preset"
    flag = "" if preset is None else f" PRESET={preset}"
    raise FileNotFoundError(
        f"no pre-trained SLATE checkpoint{which} for task {envs.resolve_name(task)!r}; looked "
        f"for a finished run (config.json, params/, summary.json) in: {', '.join(places)}. "
        f"Pre-train one with `make pretrain TASK={task}{flag}`"
    )


def load_params(run_dir: str) -> tuple[SlateConfig, Any]:
    """``(config, params)`` of a run folder's newest saved parameters."""
    if not os.path.isfile(os.path.join(run_dir, "config.json")):
        raise FileNotFoundError(f"{run_dir} is not a SLATE run folder (no config.json)")
    config = SlateConfig.from_json(json.dumps(read_run_config(run_dir)["config"])).validate()
    params_dir = os.path.join(run_dir, "params")
    if not os.path.isdir(params_dir):
        raise FileNotFoundError(f"{run_dir} has no saved parameters (no params/ folder)")
    like = jax.eval_shape(lambda k: init_params(config, k), jax.random.key(0))
    return config, Checkpointer(params_dir, keep=1).restore(like)


# ------------------------------------------------------------------------- training
def val_envs(config: SlateConfig) -> int:
    """Environments for the held-out frames: at most ``val_frames / 8``, so that each one
    contributes at least 8 consecutive frames (the slot pre-initialisation metric needs
    pairs of consecutive frames)."""
    return max(1, min(config.collect_envs, config.val_frames // 8))


def load_val_frames(config: SlateConfig, root: str, recollect: bool = False,
                    verbose: bool = True) -> FrameData:
    """The run's held-out frames (:func:`~roca_jax.slate_data.load_or_collect`, collected
    with :func:`val_envs` environments when not stored under ``root``)."""
    return load_or_collect(config.task, config.val_frames, config.seed, "val", root,
                           val_envs(config), recollect, verbose)


def epoch_permutation(seed: int, epoch: int, count: int) -> np.ndarray:
    return np.random.default_rng([seed, epoch]).permutation(count)


def batch_indices(config: SlateConfig, start: int, num_steps: int, count: int) -> np.ndarray:
    """Training-frame indices ``[num_steps, batch_size]`` of steps ``start ..``; each epoch
    a fresh permutation, the last partial batch of an epoch dropped."""
    per_epoch = count // config.batch_size
    if per_epoch < 1:
        raise ValueError(f"batch_size={config.batch_size} exceeds the {count} training frames")
    out, cache = [], {}
    for step in range(start, start + num_steps):
        epoch, i = divmod(step, per_epoch)
        if epoch not in cache:
            cache = {epoch: epoch_permutation(config.seed, epoch, count)}
        out.append(cache[epoch][i * config.batch_size:(i + 1) * config.batch_size])
    return np.stack(out)


def slate_step(params, opt_state, frames, key, config: SlateConfig, step):
    """One SLATE gradient step on uint8 ``frames [B, H, W, 3]``: :func:`slate_loss` (dVAE
    MSE + token cross-entropy; ``key`` its noise, ``step`` its Gumbel temperature), then
    :func:`make_optimizer`'s update (clipping, one Adam per parameter group; the schedules
    read the optimizer's own step count). Returns ``(params, opt_state, metrics)``: the
    loss terms, ``grad_inf_norm`` and the learning rates at ``step``. Used by
    :meth:`Pretrainer.step` and by the trainer's online SLATE (``roca_slate_online``)."""
    (_, metrics), grads = jax.value_and_grad(slate_loss, has_aux=True)(
        params, {"frames": frames}, key, config, step)
    updates, opt_state = make_optimizer(config).update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p + u, params, updates)
    metrics = {**metrics, "grad_inf_norm": global_inf_norm(grads),
               **learning_rates(step, config)}
    return params, opt_state, metrics


MEMBERS_BY = ("vmap", "map")  # how one program steps the members of a sweep


@dataclasses.dataclass(frozen=True)
class Pretrainer:
    """Compiled pieces of one configuration: ``init``, ``train_chunk`` and ``eval_batch``.

    ``members``: for a sweep (``--seeds``, ``--sweep``), one config per member, all with the
    static fields of ``config`` but their own numeric fields (learning rates, schedules,
    temperatures, clipping) and seeds; the state then carries a leading member axis and one
    compiled program steps every member on the same batches. ``None``: the single run of
    ``config``.

    ``members_by``: how that program steps the members. ``"vmap"`` batches them into one
    step (convolutions become grouped ones; on an H200 four members ran at 0.76x the
    throughput of four separate runs, ``bench_slate_h200.json``); ``"map"`` steps them one
    after another inside the program (``lax.map``), each member's step the single run's."""

    config: SlateConfig
    members: tuple[SlateConfig, ...] | None = None
    members_by: str = "vmap"

    def __post_init__(self):
        if self.members_by not in MEMBERS_BY:
            raise ValueError(f"members_by={self.members_by!r}; allowed: "
                             f"{', '.join(MEMBERS_BY)}")

    @property
    def num_members(self) -> int:
        return 1 if self.members is None else len(self.members)

    def _stacked(self):
        """``(configs with a leading member axis, seeds [M])``; every member's seed is
        replaced by the base seed inside the config (a static field) and passed apart.
        :func:`~roca_jax.config.stack_configs` refuses members whose other static fields
        differ."""
        configs = stack_configs([m.replace(seed=self.config.seed) for m in self.members])
        return configs, jnp.asarray([m.seed for m in self.members], jnp.uint32)

    def init(self) -> PretrainState:
        c = self.config
        if self.members is None:
            params = jax.jit(init_params, static_argnums=0)(c, jax.random.key(c.seed))
            opt_state = jax.jit(make_optimizer(c).init)(params)
            return PretrainState(params, opt_state, jnp.zeros((), jnp.int32))

        def init_member(config, seed):
            params = init_params(c, jax.random.key(seed))
            return PretrainState(params, make_optimizer(config).init(params),
                                 jnp.zeros((), jnp.int32))

        return jax.jit(jax.vmap(init_member))(*self._stacked())

    def step(self, state: PretrainState, frames):
        if self.members is None:
            return _member_step(state, self.config, jax.random.key(self.config.seed), frames)
        configs, seeds = self._stacked()
        keys = jax.vmap(jax.random.key)(seeds)
        if self.members_by == "map":
            return jax.lax.map(lambda m: _member_step(*m, frames), (state, configs, keys))
        return jax.vmap(_member_step, in_axes=(0, 0, 0, None))(state, configs, keys, frames)

    def train_chunk(self, state: PretrainState, frames) -> tuple[PretrainState, dict]:
        """``(state, frames [S, B, H, W, 3]) -> (state, metrics [S] or [S, M])``: S steps.

        On accelerators the S steps run in one compiled ``lax.scan``. On the CPU each step is
        its own compiled call: XLA:CPU runs convolutions inside a loop body about 15x slower
        than at the top level of a program (measured on the tiny test model)."""
        if jax.default_backend() != "cpu":
            return _compiled_chunk(self)(state, frames)
        step, out = _compiled_step(self), []
        for i in range(frames.shape[0]):
            state, metrics = step(state, frames[i])
            out.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.stack(xs), *out)

    def member(self, tree, i: int):
        """Member ``i``'s part of a pytree with the member axis (``state.params``, ...); the
        tree itself for a single run."""
        if self.members is None:
            return tree
        return jax.tree.map(lambda x: x[i], tree)

    def member_config(self, i: int) -> SlateConfig:
        return self.config if self.members is None else self.members[i]

    @property
    def eval_batch(self):
        return _compiled_eval(self)


def _member_step(state: PretrainState, config: SlateConfig, base_key, frames):
    """One step of one member: its noise comes from ``fold_in(base_key, step)``, where
    ``base_key`` is ``key(seed)``."""
    key = jax.random.fold_in(base_key, state.step)
    params, opt_state, metrics = slate_step(state.params, state.opt_state, frames, key, config,
                                            state.step)
    return PretrainState(params, opt_state, state.step + 1), metrics


_CHUNKS: dict = {}


def _compiled_step(trainer: Pretrainer):
    fn = _CHUNKS.get(("step", trainer))
    if fn is None:
        fn = _CHUNKS[("step", trainer)] = jax.jit(trainer.step)
    return fn


def _compiled_chunk(trainer: Pretrainer):
    fn = _CHUNKS.get(("chunk", trainer))
    if fn is None:
        # Donating the state saves a copy of params and optimizer state on accelerators; the
        # CPU backend cannot reuse donated buffers.
        donate = () if jax.default_backend() == "cpu" else (0,)
        fn = jax.jit(lambda state, frames: jax.lax.scan(trainer.step, state, frames),
                     donate_argnums=donate)
        _CHUNKS[("chunk", trainer)] = fn
    return fn


def _eval_fn(config: SlateConfig, num_ids: int):
    """Per-pair validation metrics of a batch of consecutive frames ``(t, t + 1)``, each
    ``[B]``: on frame t ``dvae_mse``, ``cross_entropy``, ``cross_entropy_other_slots`` (the
    decoder given the slots of another frame of the batch: the gap to ``cross_entropy`` is
    what the slots tell the decoder), ``fg_ari``, ``ocrl_ari`` (the OCRL code's logged
    ``ari``, :func:`~roca_jax.fg_ari.ocrl_ari`, beside the paper's figure) and the sums of
    :func:`~roca_jax.fg_ari.object_binding` ``purity``, ``shared``, ``objects`` (no dropout,
    Gumbel temperature ``tau``, fixed keys); and for slot pre-initialisation ``tracked`` (objects
    visible in both frames), ``kept`` (of those, objects whose majority slot at t + 1, with
    slot attention started from the slots of t, is their slot at t) and ``kept_random`` (the
    same with a fresh random initialisation at t + 1, the chance baseline)."""
    model = make_model(config)
    r, k = config.resolution, config.num_slots

    def labels_of(attention, shape):
        return attention_labels(attention.reshape(-1, k, r, r), shape[1], shape[2])

    def fn(params, frames, masks, next_frames, next_masks, tau):
        images = preprocess(frames, r)
        key = jax.random.fold_in(jax.random.key(config.seed), 2**30)
        k_gumbel, k_slots, k_next = jax.random.split(key, 3)
        out = model.apply(params, images, tau, False,
                          rngs={"gumbel": k_gumbel, "slots": k_slots})
        mse = jnp.sum(jnp.square(images - out["recon"]), axis=(1, 2, 3))
        tokens = out["tokens"]

        def token_ce(logits):
            log_probs = jax.nn.log_softmax(logits, axis=-1)
            return -jnp.sum(jnp.take_along_axis(log_probs, tokens[..., None], -1), (1, 2))

        ce = token_ce(out["logits"])
        # The decoder reading another frame's slots: how much the slots tell it.
        other = jnp.roll(out["slots"], 1, axis=0)
        ce_other = token_ce(model.apply(
            params, tokens, other,
            method=lambda m, t, z: m.decoder(t, m.slot_proj(z), deterministic=True)))
        masks, next_masks = masks.astype(jnp.int32), next_masks.astype(jnp.int32)
        maps = attention_maps(out["attention"].reshape(-1, k, r, r), *masks.shape[1:])
        labels = attention_labels(maps, *masks.shape[1:])  # at mask resolution: argmax only
        ari = fg_ari(labels, masks, k, num_ids)
        ocrl = ocrl_ari(maps, masks, num_ids)
        purity, shared, objects = object_binding(labels, masks, k, num_ids)
        next_images = preprocess(next_frames, r)
        _, pre = model.apply(params, next_images, out["slots"], method=Slate.encode)
        _, fresh = model.apply(params, next_images, None, method=Slate.encode,
                               rngs={"slots": k_next})
        kept, tracked = slot_stability(labels, masks, labels_of(pre, masks.shape), next_masks,
                                       k, num_ids)
        kept_random, _ = slot_stability(labels, masks, labels_of(fresh, masks.shape),
                                        next_masks, k, num_ids)
        return {"dvae_mse": mse, "cross_entropy": ce, "cross_entropy_other_slots": ce_other,
                "fg_ari": ari, "ocrl_ari": ocrl, "purity": purity, "shared": shared,
                "objects": objects, "touching": touching_pairs(masks, num_ids),
                "kept": kept,
                "kept_random": kept_random, "tracked": tracked}

    return jax.jit(fn)


def _compiled_eval(trainer: Pretrainer):
    def get(num_ids):
        key = ("eval", trainer.config, num_ids)
        if key not in _CHUNKS:
            _CHUNKS[key] = _eval_fn(trainer.config, num_ids)
        return _CHUNKS[key]

    return get


def evaluate(trainer: Pretrainer, params, data: FrameData, step: int,
             member: int = 0, by_touching: bool = False) -> dict:
    """Held-out metrics over every frame that has a next frame in the same episode (batches
    of ``eval_batch``, the last one padded): means of ``dvae_mse``, ``cross_entropy``,
    ``cross_entropy_other_slots``, ``fg_ari``, ``ocrl_ari``; ``fg_ari_isolated`` (FG-ARI over
    the frames where no two objects touch, :func:`~roca_jax.fg_ari.touching_pairs`; NaN when
    every frame has touching objects) and ``frames_isolated`` (their fraction);
    ``object_purity`` and ``objects_sharing_a_slot`` (:func:`~roca_jax.fg_ari.object_binding`:
    objects split over slots, objects merged on one, over every object present);
    ``slot_stability`` and ``slot_stability_random`` (objects kept on their slot from t to
    t + 1 with and without slot pre-initialisation, over objects seen in both). ``params``
    are one member's (``member``, whose Gumbel temperature at ``step`` is used); every
    member is evaluated with the same noise, by one compiled program. With
    ``by_touching``, also ``fg_ari_by_touching``: for each count of touching object pairs
    found in a frame (as a string, ``"0"`` up), the number of frames with that count and
    their mean FG-ARI, to tell merged neighbours apart from other binding failures."""
    c = trainer.config
    if data.masks is None:
        raise DataError(f"the validation frames of {c.task} have no object-id masks")
    pairs = data.consecutive_pairs()
    if len(pairs) == 0:
        raise DataError(f"the {len(data)} validation frames of {c.task} hold no consecutive "
                        f"pair (collected with {data.num_envs} environments)")
    masks = np.asarray(data.masks)
    num_ids = int(masks.max()) + 1
    fn = trainer.eval_batch(max(num_ids, 2))
    tau = gumbel_temperature(jnp.int32(step), trainer.member_config(member))
    parts: dict[str, list] = {}
    n, e = len(pairs), data.num_envs
    for start in range(0, n, c.eval_batch):
        idx = pairs[np.arange(start, start + c.eval_batch) % n]
        out = fn(params, np.asarray(data.frames[idx]), masks[idx],
                 np.asarray(data.frames[idx + e]), masks[idx + e], tau)
        real = min(c.eval_batch, n - start)
        for name, value in out.items():
            parts.setdefault(name, []).append(np.asarray(value)[:real])
    v = {name: np.concatenate(p) for name, p in parts.items()}
    tracked = max(float(v["tracked"].sum()), 1.0)
    objects = max(float(v["objects"].sum()), 1.0)
    extra = {}
    if by_touching:
        extra["fg_ari_by_touching"] = {
            str(int(k)): {"frames": int(np.sum(v["touching"] == k)),
                          "fg_ari": _mean_where(v["fg_ari"], v["touching"] == k)}
            for k in np.unique(v["touching"])}
    return {**extra, "dvae_mse": float(v["dvae_mse"].mean()),
            "cross_entropy": float(v["cross_entropy"].mean()),
            "cross_entropy_other_slots": float(v["cross_entropy_other_slots"].mean()),
            "fg_ari": float(np.nanmean(v["fg_ari"])),
            "ocrl_ari": float(np.nanmean(v["ocrl_ari"])),
            "fg_ari_isolated": _mean_where(v["fg_ari"], v["touching"] == 0),
            "frames_isolated": float(np.mean(v["touching"] == 0)),
            "object_purity": float(v["purity"].sum()) / objects,
            "objects_sharing_a_slot": float(v["shared"].sum()) / objects,
            "slot_stability": float(v["kept"].sum()) / tracked,
            "slot_stability_random": float(v["kept_random"].sum()) / tracked}


def _mean_where(values: np.ndarray, where: np.ndarray) -> float:
    """NaN-skipping mean of ``values[where]``; NaN when nothing is left."""
    picked = values[where]
    picked = picked[~np.isnan(picked)]
    return float(picked.mean()) if picked.size else float("nan")


# ---------------------------------------------------------------------------- logging
def _rows(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def _append(path: str, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def plot_curves(rows: list[dict], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in rows if r["kind"] == "train"]
    val = [r for r in rows if r["kind"] == "val"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, name, label in ((axes[0], "dvae_mse", "dVAE reconstruction MSE"),
                            (axes[1], "cross_entropy", "token cross-entropy")):
        ax.plot([r["step"] for r in train], [r[name] for r in train], label="train")
        ax.plot([r["step"] for r in val], [r[name] for r in val], "o-", label="held-out")
        if name == "cross_entropy" and all("cross_entropy_other_slots" in r for r in val):
            ax.plot([r["step"] for r in val], [r["cross_entropy_other_slots"] for r in val],
                    "o--", label="held-out, another frame's slots")
        ax.set_yscale("log")
        ax.set_title(label)
        ax.set_xlabel("step")
        ax.legend()
    steps = [r["step"] for r in val]
    axes[2].plot(steps, [r["fg_ari"] for r in val], "o-", label="FG-ARI")
    axes[2].plot(steps, [r["slot_stability"] for r in val], "s-",
                 label="objects kept on their slot, t -> t+1 (pre-initialised)")
    axes[2].plot(steps, [r["slot_stability_random"] for r in val], "s--",
                 label="same, random slot init")
    axes[2].set_ylim(0, 1.02)
    axes[2].set_title("held-out slot quality")
    axes[2].set_xlabel("step")
    axes[2].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def _bar(done: float, width: int = 20) -> str:
    filled = int(width * min(max(done, 0.0), 1.0))
    return "#" * filled + "." * (width - filled)


def _duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    h, rem = divmod(seconds, 3600)
    return f"{h}h{rem // 60:02d}m" if h else f"{rem // 60}m{rem % 60:02d}s"


# ------------------------------------------------------------------------------- CLI
def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python -m roca_jax.pretrain", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="navigation5x5",
                        help="task name, case and '_' ignored: "
                        + ", ".join(envs.registered_names()))
    parser.add_argument("--preset", default=None,
                        help=f"{' or '.join(PRESETS)} (default: quick on a CPU, paper on an "
                        "accelerator)")
    parser.add_argument("--steps", type=int, default=None,
                        help="training steps (default: the preset's; paper: 100 epochs)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a SlateConfig field (repeatable), e.g. --set batch_size=64")
    parser.add_argument("--members-by", choices=MEMBERS_BY, default=None,
                        help="how one program steps the members of --seeds/--sweep: vmap "
                        "(batched; the default) or map (one after another, lax.map); a "
                        "resumed run keeps its own unless given")
    parser.add_argument("--seeds", type=int, default=1,
                        help="independent seeds (the config's seed, seed + 1, ...), vmapped "
                        "in one compiled program; each gets a run folder under members/")
    parser.add_argument("--sweep", action="append", default=[], metavar="FIELD=V1,V2,...",
                        help="a grid over numeric SlateConfig fields (repeatable: the product "
                        "of all), every point with every seed, in one compiled program, e.g. "
                        "--sweep lr_encoder=1e-4,3e-4")
    parser.add_argument("--run-dir", default=None,
                        help="run folder (default checkpoints/slate/<Task>)")
    add_nondeterministic_argument(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in the run folder from its newest checkpoint")
    parser.add_argument("--overwrite", action="store_true",
                        help="start afresh in a run folder that already holds a run")
    parser.add_argument("--stop-after", type=int, default=None, metavar="N",
                        help="stop after about N steps in this invocation (rounded up to a "
                        "multiple of steps_per_call; checkpointed, continue with --resume)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                        help="stop once this many seconds have passed since the start (at the "
                        "end of the current chunk; checkpointed, continue with --resume): for "
                        "machines lent for a fixed time")
    parser.add_argument("--data-root", default=os.path.join("data", "slate"),
                        help="where random-policy frames are stored and reused")
    parser.add_argument("--recollect-data", action="store_true",
                        help="collect the frames again even if stored ones exist")
    return parser.parse_args(argv)


def _overrides(args, error) -> dict:
    """The config fields given on the command line: ``--set`` and ``--steps``."""
    overrides = parse_overrides(args.set, error)
    if args.steps is not None:
        overrides["steps"] = args.steps
    return overrides


def _build_config(args, error) -> tuple[SlateConfig, str]:
    preset = default_preset(args.preset)
    return make_slate_config(args.task, preset, **_overrides(args, error)), preset


def member_dir(run_dir: str, i: int) -> str:
    """Run folder of sweep member ``i`` inside the sweep's folder ``run_dir``."""
    return os.path.join(run_dir, "members", f"m{i}")


#: The config fields a resumed run may change (``--resume --steps N`` or ``--set``): how long
#: it runs and how often it logs, evaluates and checkpoints. The schedules depend on their own
#: lengths (warm-up, half-life, temperature steps), not on the total, so a longer run is the
#: same run carried on.
RESUME_FIELDS = ("steps", "epochs", "log_every", "eval_every", "checkpoint_every")


def _rewrite_configs(run_dir, member_dirs, config, members, changed) -> None:
    """Record the changed loop fields of a resumed run in its (and its members') config.json,
    with the changes listed under ``resumed_with``."""
    folders = [(run_dir, config), *zip(member_dirs, members or (), strict=True)]
    for folder, own in folders:
        path = os.path.join(folder, "config.json")
        with open(path) as f:
            saved = json.load(f)
        saved["config"] = json.loads(own.to_json())
        saved.setdefault("resumed_with", []).append(changed)
        with open(path, "w") as f:
            json.dump(saved, f, indent=2)


def _truncate_rows(path: str, step: int) -> None:
    rows = [r for r in _rows(path) if r["step"] <= step]
    with open(path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)


def main(argv=None) -> dict:
    t_start = time.perf_counter()
    args = parse_args(argv)
    deterministic = request_gpu_determinism(not args.nondeterministic)

    def error(message):
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2)

    if args.time_limit is not None and not args.time_limit > 0:
        error(f"--time-limit={args.time_limit} must be positive")
    try:
        if args.resume:
            run_dir = args.run_dir or default_run_dir(args.task, default_preset(args.preset))
            if not os.path.isfile(os.path.join(run_dir, "config.json")):
                error(f"--resume needs a run folder holding config.json; {run_dir!r} has none")
            saved = read_run_config(run_dir)
            config = SlateConfig.from_json(json.dumps(saved["config"])).validate()
            preset = saved.get("preset", "?")
            sweep, num_seeds = saved.get("sweep", {}), saved.get("seeds", 1)
            members_by = args.members_by or saved.get("members_by", "vmap")
            if args.sweep or args.seeds != 1:
                error("--resume continues the saved run with its own members; drop --seeds "
                      "and --sweep")
            # Settings repeated from the original command line are no change.
            changed = {name: value for name, value in _overrides(args, error).items()
                       if getattr(config, name) != value}
            fixed = sorted(set(changed) - set(RESUME_FIELDS))
            if fixed:
                error(f"--resume keeps the saved config; {fixed} cannot change in a resumed "
                      f"run (only {', '.join(RESUME_FIELDS)} can)")
            config = config.replace(**changed).validate()
            print(f"resuming {run_dir} with its saved config"
                  + (f", changing {changed}" if changed else ""))
        else:
            config, preset = _build_config(args, error)
            if args.seeds < 1:
                error(f"--seeds={args.seeds} must be at least 1")
            sweep, num_seeds = parse_sweep(args.sweep, SlateConfig, error), args.seeds
            members_by = args.members_by or "vmap"
            run_dir = args.run_dir or default_run_dir(config.task, preset)
            claim_run_dir(run_dir, args.overwrite, RUN_FILES, error)
        configs, seeds, points = sweep_members(config, sweep, num_seeds, config.seed)
        members = tuple(c.replace(seed=s) for c, s in zip(configs, seeds, strict=True))
        if len(members) == 1:
            config, members = members[0], None
        train_data = load_or_collect(config.task, config.num_frames, config.seed, "train",
                                     args.data_root, config.collect_envs, args.recollect_data)
        val_data = load_val_frames(config, args.data_root, args.recollect_data)
    except (ValueError, FileNotFoundError, json.JSONDecodeError) as err:
        error(str(err))
    if val_data.masks is None:
        error(f"{config.task} gives no object-id masks (no object_id_mask method), so the "
              "held-out FG-ARI cannot be computed")
    if config.batch_size > len(train_data):
        error(f"batch_size={config.batch_size} exceeds num_frames={len(train_data)}")

    os.makedirs(run_dir, exist_ok=True)
    metrics_path = os.path.join(run_dir, "metrics.jsonl")
    trainer = Pretrainer(config, members, members_by)
    num_members = trainer.num_members
    member_dirs = [member_dir(run_dir, i) for i in range(num_members)] if members else []
    ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"))
    params_ckpts = ([Checkpointer(os.path.join(run_dir, "params"), keep=1)] if not members
                    else [Checkpointer(os.path.join(d, "params"), keep=1) for d in member_dirs])
    device = jax.devices()[0].device_kind
    data_meta = {"train": train_data.meta["count"], "val": val_data.meta["count"],
                 "root": args.data_root}
    if args.resume:  # refused or finished before anything is compiled
        step = ckpt.latest_step()
        if step is None:
            error(f"no checkpoint in {ckpt.directory} to resume from")
        if step > config.total_steps:
            error(f"--steps {config.total_steps} is below step {step:,}, which the run in "
                  f"{run_dir} has reached; a resumed run can only grow")
        summary_path = os.path.join(run_dir, "summary.json")
        if step >= config.total_steps and os.path.isfile(summary_path):
            print(f"{run_dir} finished at step {step:,} of {config.total_steps:,}; nothing to "
                  "do (train on with --resume --steps N, N larger)")
            with open(summary_path) as f:
                return json.load(f)
    t0 = time.perf_counter()
    state = trainer.init()
    if args.resume:
        try:
            state = ckpt.restore(state, step)
        except ValueError as err:
            error(str(err))
        for path in [metrics_path] + [os.path.join(d, "metrics.jsonl") for d in member_dirs]:
            _truncate_rows(path, step)
        print(f"restored checkpoint at step {step:,} of {config.total_steps:,}")
        if changed:
            _rewrite_configs(run_dir, member_dirs, config, members, changed)
    else:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump({"config": json.loads(config.to_json()), "preset": preset,
                       "device": device, "host_cpu": host_cpu(), "data": data_meta,
                       "sweep": sweep, "seeds": num_seeds, "members_by": members_by,
                       "deterministic_gpu": deterministic}, f, indent=2)
        open(metrics_path, "w").close()
        for i, d in enumerate(member_dirs):
            os.makedirs(d, exist_ok=True)
            with open(os.path.join(d, "config.json"), "w") as f:
                json.dump({"config": json.loads(members[i].to_json()), "preset": preset,
                           "device": device, "data": data_meta,
                           "sweep_member": {"run_dir": run_dir, "member": i,
                                            "point": points[i], "seed": members[i].seed}},
                          f, indent=2)
            open(os.path.join(d, "metrics.jsonl"), "w").close()

    start = int(np.asarray(state.step).reshape(-1)[0])
    total = config.total_steps
    stop = total
    if args.stop_after is not None:
        spc = config.steps_per_call
        stop = min(total, -(-(start + max(args.stop_after, 1)) // spc) * spc)
    print(f"{config.task}: SLATE ({preset}) {config.num_slots} slots x {config.slot_size}, "
          f"resolution {config.resolution}, vocab {config.vocab_size}; {len(train_data):,} "
          f"training / {len(val_data):,} held-out frames; {total:,} steps of batch "
          f"{config.batch_size}; run folder {run_dir}", flush=True)
    if members:
        print(f"sweep of {len(members) // num_seeds} grid point(s) x {num_seeds} seed(s) = "
              f"{len(members)} members in one program: {sweep or '(seeds only)'}; member "
              f"folders {os.path.join(run_dir, 'members')}", flush=True)

    def next_boundary(step):
        nxt = [stop]
        for every in (config.steps_per_call, config.log_every, config.eval_every,
                       config.checkpoint_every):
            nxt.append((step // every + 1) * every)
        return min(nxt)

    def record(row: dict, i: int | None) -> None:
        """A metrics row of the single run, or of member ``i`` (to the sweep's file, tagged,
        and to the member's own)."""
        if i is None:
            _append(metrics_path, row)
            return
        _append(metrics_path, {**row, "member": i})
        _append(os.path.join(member_dirs[i], "metrics.jsonl"), row)

    window: list[dict] = []
    t_window, steps_window = time.perf_counter(), 0
    t_train, steps_done = time.perf_counter(), 0
    last_val: list[dict] = [{} for _ in range(num_members)]
    step = start
    while step < stop:
        n = next_boundary(step) - step
        idx = batch_indices(config, step, n, len(train_data))
        frames = np.asarray(train_data.frames[idx.reshape(-1)])
        frames = frames.reshape(n, config.batch_size, *frames.shape[1:])
        state, metrics = trainer.train_chunk(state, frames)
        metrics = {k: np.asarray(v).reshape(n, num_members) for k, v in metrics.items()}
        step += n
        steps_window += n
        steps_done += n
        window.append(metrics)
        if args.time_limit is not None and time.perf_counter() - t_start > args.time_limit:
            stop = step  # log, checkpoint and stop here
        finite = np.isfinite(metrics["loss"]).all(axis=0)
        if not finite.all():
            which = (f" (sweep members {np.flatnonzero(~finite).tolist()})" if members
                     else "")
            print(f"error: non-finite loss at step {step:,}{which}; the last good checkpoint "
                  f"is number {ckpt.latest_step()} in {ckpt.directory}", file=sys.stderr)
            raise SystemExit(1)
        if step % config.log_every == 0 or step == stop:
            seconds = time.perf_counter() - t_window
            rate = steps_window / max(seconds, 1e-9)
            means = {k: np.concatenate([w[k] for w in window]).mean(axis=0) for k in window[0]}
            for i in range(num_members):
                row = {k: float(v[i]) for k, v in means.items()}
                row.update(kind="train", step=step, steps_per_s=rate)
                record(row, i if members else None)
            eta = (total - step) / max(rate, 1e-9)
            loss = means["loss"]
            loss_text = (f"loss {loss[0]:9.3f}" if not members
                         else f"loss {loss.min():9.3f}..{loss.max():.3f}")
            print(f"[{_bar(step / total)}] step {step:>8,}/{total:,}  {loss_text}"
                  f"  mse {means['dvae_mse'].mean():8.3f}  ce "
                  f"{means['cross_entropy'].mean():8.3f}  tau {means['tau'].mean():.3f}  "
                  f"{rate:6.2f} steps/s  ETA {_duration(eta)}", flush=True)
            window, t_window, steps_window = [], time.perf_counter(), 0
        if step % config.eval_every == 0 or step == total:
            t_eval = time.perf_counter()
            for i in range(num_members):
                last_val[i] = evaluate(trainer, trainer.member(state.params, i), val_data,
                                       step, i)
                record({"kind": "val", "step": step, **last_val[i]}, i if members else None)
            if not members:
                v = last_val[0]
                print(f"    held-out at step {step:,}: FG-ARI {v['fg_ari']:.4f} (frames with no "
                      f"touching objects {v['fg_ari_isolated']:.3f}; object "
                      f"purity {v['object_purity']:.3f}, sharing a slot "
                      f"{v['objects_sharing_a_slot']:.3f}; the OCRL code's ari "
                      f"{v['ocrl_ari']:.3f})  mse "
                      f"{v['dvae_mse']:.3f}  ce {v['cross_entropy']:.3f} (other "
                      f"frame's slots {v['cross_entropy_other_slots']:.3f})  slots kept "
                      f"{v['slot_stability']:.3f} (random init "
                      f"{v['slot_stability_random']:.3f})  "
                      f"({time.perf_counter() - t_eval:.1f}s)", flush=True)
            else:
                aris = "  ".join(f"m{i} {v['fg_ari']:.3f}" for i, v in enumerate(last_val))
                print(f"    held-out FG-ARI at step {step:,}: {aris}  "
                      f"({time.perf_counter() - t_eval:.1f}s)", flush=True)
            t_window += time.perf_counter() - t_eval
        if step % config.checkpoint_every == 0 or step == stop:
            ckpt.save(step, state)
            for i, params_ckpt in enumerate(params_ckpts):
                params_ckpt.save(step, trainer.member(state.params, i))
    train_seconds = time.perf_counter() - t_train

    def summary_of(i: int, folder: str) -> dict:
        return {"task": config.task, "preset": preset, "run_dir": folder, "step": step,
                "total_steps": total, "device": device,
                "steps_per_s": steps_done / max(train_seconds, 1e-9),
                "wall_s": time.perf_counter() - t0,
                **{f"val_{k}": v for k, v in last_val[i].items()}}

    if step < total:
        print(f"stopped at step {step:,} of {total:,}; continue with --resume --run-dir "
              f"{run_dir}")
        return {**summary_of(0, run_dir), "stopped_at": step}
    title = f"SLATE {config.task} ({preset})"
    if not members:
        summary = summary_of(0, run_dir)
        with open(os.path.join(run_dir, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        plot_curves(_rows(metrics_path), os.path.join(run_dir, "curves.png"), title)
        print(f"done: held-out FG-ARI {last_val[0].get('fg_ari', math.nan):.4f} after "
              f"{step:,} steps; {summary['steps_per_s']:.2f} steps/s; parameters in "
              f"{os.path.join(run_dir, 'params')}")
        return summary
    table = []
    for i, d in enumerate(member_dirs):
        member_summary = {**summary_of(i, d), "sweep_member": {"run_dir": run_dir, "member": i,
                                                               "point": points[i],
                                                               "seed": members[i].seed}}
        with open(os.path.join(d, "summary.json"), "w") as f:
            json.dump(member_summary, f, indent=2)
        plot_curves(_rows(os.path.join(d, "metrics.jsonl")), os.path.join(d, "curves.png"),
                    f"{title} member {i}: {points[i]} seed {members[i].seed}")
        table.append({"member": i, "run_dir": d, "point": points[i], "seed": members[i].seed,
                      "fg_ari": last_val[i].get("fg_ari", math.nan)})
    best = max(table, key=lambda r: -math.inf if math.isnan(r["fg_ari"]) else r["fg_ari"])
    summary = {**summary_of(best["member"], run_dir), "sweep": sweep, "seeds": num_seeds,
               "members": table, "best": best}
    with open(os.path.join(run_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(f"done after {step:,} steps; {summary['steps_per_s']:.2f} steps/s for all "
          f"{len(members)} members; held-out FG-ARI per member:")
    for r in table:
        print(f"  m{r['member']}: {r['fg_ari']:.4f}  {r['point'] or ''} seed {r['seed']}  "
              f"({r['run_dir']})")
    print(f"best: m{best['member']} (a complete SLATE run folder: copy it to "
          f"{os.path.join(PRETRAINED_ROOT, run_name(config.task, preset))} to make it the "
          "task's encoder)")
    return summary


if __name__ == "__main__":
    main()
