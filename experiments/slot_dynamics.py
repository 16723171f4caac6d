"""How the observations a world model must predict change from step to step, and how much
of that change ROCA's transition model can learn, under the uniform random policy:

    python -m experiments.slot_dynamics [--task navigation5x5] [--preset paper]
        [--obs slots|state] [--steps 4096] [--repeat 0] [--fresh-scheme] [--chain-ari 0]
        [--fit-steps 0] [--set FIELD=VALUE ...] [--seed 0] [--out FILE.json]

The trainer's own prefill (``Trainer.init``: ``num_envs`` environments, the random policy,
slots chained from step to step as in training) collects ``--steps`` transitions. For each
it measures the change ``||z' - z||^2`` summed over slots and features, the transition loss
of a model that predicts no change (the trainer's ``transition_copy_loss``), split into

- *static* steps, where the frame did not change (a move into a wall or another object; with
  ``--obs state``, where the object vectors did not): any change of the slots there is the
  encoder's, not the world's, and no transition model can predict it from ``(z, a)`` alone
  except as a function of ``z``;
- *moving* steps, with the share of the change that falls in the one slot that changed most
  (1.0 when one slot carries the moved object and the others stay put).

``--chain-ari STEPS`` scores the slots' attention against the object-id masks along the
chain (FG-ARI by steps since the episode began, beside fresh encodings of the same frames).
``--fresh-scheme`` measures the same for the other reading of the paper's slot
pre-initialisation: ``z_t`` from fresh random slots at every step, only ``z_(t+1)`` from
``z_t``.

With ``--fit-steps N`` it then trains a fresh world model of the preset's sizes on 90% of the
transitions with ROCA's ``J_WM`` (``losses.world_model_loss``, the trainer's optimiser and
learning rate, ``batch_size`` rows per step) and reports the held-out transition and reward
losses against the copy baseline ten times along the way: the fraction of the slots' change
the model learns to predict.
"""

from __future__ import annotations

import argparse
import datetime
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import write_result
from roca_jax.cli import parse_overrides
from roca_jax.config import make_config
from roca_jax.losses import Transition, action_vector, init_params, predict, world_model_loss
from roca_jax.trainer import _adam, _adam_step, make_train


def collect(args):
    """The prefilled buffer's transitions as numpy arrays, and the trainer."""
    config = make_config(args.task, args.preset, obs_mode=args.obs, prefill_steps=args.steps,
                         buffer_size=args.steps, store_frames=args.obs == "slots",
                         **args.overrides)
    config = config.replace(buffer_size=config.prefill_iters * config.num_envs)
    trainer = make_train(config)
    runner = jax.jit(trainer.init)(jax.random.key(args.seed), config)
    data = jax.device_get(runner.buffer.data)
    if args.obs == "slots":
        frames, next_frames, tr = data.frames, data.next_frames, data.transition
        static = np.all(frames == next_frames, axis=(1, 2, 3))
    else:
        tr = data
        static = np.all(tr.obs == tr.next_obs, axis=(1, 2))
    out = dict(obs=np.asarray(tr.obs, np.float32), next_obs=np.asarray(tr.next_obs, np.float32),
               action=np.asarray(tr.action), reward=np.asarray(tr.reward, np.float32),
               terminated=np.asarray(tr.terminated, np.float32), static=static)
    if args.obs == "slots":
        out["frames"], out["next_frames"] = np.asarray(frames), np.asarray(next_frames)
    return trainer, config, out


def repeat_encoding(trainer, d, repeats: int, rows: int = 64) -> list[float]:
    """Slots mode: the first ``rows`` stored frames encoded again and again, each time from
    the slots of the time before (as a static step does), starting from their stored slots;
    the mean change ``||z_(n+1) - z_n||^2`` of each re-encoding. It falls to 0 where slot
    attention has a fixed point on an unchanged frame."""
    frames, z = jnp.asarray(d["frames"][:rows]), jnp.asarray(d["obs"][:rows])
    encode = jax.jit(trainer.encode_frames)
    out = []
    for _ in range(repeats):
        new = encode(frames, z)
        out.append(float(jnp.mean(jnp.sum(jnp.square(new - z), axis=(-2, -1)))))
        z = new
    return out


def change_stats(d) -> dict:
    change = d["next_obs"] - d["obs"]
    per_slot = np.sum(np.square(change), axis=-1)  # [N, K]
    total = per_slot.sum(-1)
    static, moving = d["static"], ~d["static"]
    share = per_slot.max(-1) / np.maximum(total, 1e-12)
    scale = np.sum(np.square(d["obs"]), axis=(1, 2))
    spread = np.sum(np.var(d["obs"], axis=0))
    return {
        "transitions": int(len(total)),
        "static_fraction": float(static.mean()),
        "copy_loss": float(total.mean()),
        "copy_loss_static": float(total[static].mean()) if static.any() else None,
        "copy_loss_moving": float(total[moving].mean()) if moving.any() else None,
        "share_of_static_in_copy_loss": float(total[static].sum() / max(total.sum(), 1e-12)),
        "top_slot_share_moving": float(share[moving].mean()) if moving.any() else None,
        "obs_sq_norm": float(scale.mean()),
        "obs_total_variance": float(spread),
    }


def fresh_scheme(trainer, d, seed: int, rows: int = 128) -> dict:
    """Slots mode: the other reading of the paper's pre-initialisation, where ``z_t`` is
    encoded from fresh random slots at every step and only ``z_(t+1)`` starts from ``z_t``:
    :func:`change_stats` of those pairs, for the same frames. ``fresh_vs_fresh``: the mean
    ``||z - z_2||^2`` of two fresh encodings of each frame (other noise), for scale."""
    encode = jax.jit(trainer.encode_frames)
    z, z_next, z_other = [], [], []
    for i in range(0, len(d["obs"]), rows):
        frames = jnp.asarray(d["frames"][i:i + rows])
        fresh = jnp.ones(frames.shape[0], bool)
        k1, k2 = jax.random.split(jax.random.fold_in(jax.random.key(seed), i))
        zt = encode(frames, trainer.fresh_slots(k1, frames.shape[0]), fresh=fresh)
        z.append(np.asarray(zt))
        z_next.append(np.asarray(encode(jnp.asarray(d["next_frames"][i:i + rows]), zt)))
        z_other.append(np.asarray(encode(frames, trainer.fresh_slots(k2, frames.shape[0]),
                                         fresh=fresh)))
    z, z_next, z_other = (np.concatenate(x) for x in (z, z_next, z_other))
    stats = change_stats({"obs": z, "next_obs": z_next, "static": d["static"]})
    stats["fresh_vs_fresh"] = float(np.mean(np.sum(np.square(z_other - z), axis=(1, 2))))
    return stats


#: Chain ages (steps since the episode's first frame) grouped for :func:`chain_fg_ari`.
AGE_BINS = ((0, 1), (1, 5), (5, 20), (20, 50), (50, 100))


def chain_fg_ari(trainer, steps: int, num_envs: int, seed: int) -> dict:
    """Slots mode: FG-ARI of the slots along the trainer's chain, by how long the chain has
    run. ``num_envs`` environments take ``steps`` uniform random actions; each frame is
    encoded as training does (an episode's first frame from fresh slots, every later one from
    the previous frame's slots, with the trainer's ``slate_preinit_iterations``), and the
    argmax of its slot attention is scored against the object-id mask. Also the FG-ARI of the
    same frames encoded from fresh slots, the encoder's trained use, for comparison.
    Returns mean FG-ARI per chain-age bin (:data:`AGE_BINS`) for both."""
    from roca_jax import slate as slate_lib
    from roca_jax.fg_ari import fg_ari

    env, env_params = trainer.env, trainer.env_params
    if not callable(getattr(env, "object_id_mask", None)):
        raise ValueError(f"task {trainer.config.task!r} has no object-id masks to score")
    c, params = trainer.encoder.config, trainer._slate_params()
    space = env.action_space(env_params)
    key = jax.random.key(seed)
    k_reset, key = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, num_envs), env_params)
    num_ids = int(jax.vmap(env.object_id_mask, in_axes=(0, None))(state, env_params).max()) + 1
    num_ids = max(num_ids, int(getattr(env, "num_objects", 0)) + 1)

    @jax.jit
    def score(k, frames, state, prev, start):
        masks = jax.vmap(env.object_id_mask, in_axes=(0, None))(state, env_params)
        fresh = trainer.fresh_slots(k, num_envs)
        init = fresh if prev is None else jnp.where(start[:, None, None], fresh, prev)
        slots, attn = slate_lib.encode(params, frames, None, init, config=c,
                                       return_attention=True, fresh=start)
        _, attn_fresh = slate_lib.encode(params, frames, None, fresh, config=c,
                                         return_attention=True,
                                         fresh=jnp.ones(num_envs, bool))
        h, w = masks.shape[1:]
        chained = fg_ari(slate_lib.attention_labels(attn, h, w), masks, c.num_slots, num_ids)
        fresh_ari = fg_ari(slate_lib.attention_labels(attn_fresh, h, w), masks, c.num_slots,
                           num_ids)
        return slots, chained, fresh_ari

    @jax.jit
    def step(k, state):
        k_act, k_step = jax.random.split(k)
        actions = jax.vmap(space.sample)(jax.random.split(k_act, num_envs))
        obs, state, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, num_envs), state, actions, env_params)
        return obs, state

    age = np.zeros(num_envs, int)
    ages, chained, fresh = [], [], []
    prev, start = None, jnp.ones(num_envs, bool)
    for _ in range(steps):
        key, k_score, k_step = jax.random.split(key, 3)
        prev, a, b = score(k_score, obs, state, prev, start)
        ages.append(age.copy())
        chained.append(np.asarray(a))
        fresh.append(np.asarray(b))
        obs, state = step(k_step, state)
        start = jnp.asarray(np.asarray(state.step) == 0)
        age = np.where(np.asarray(start), 0, age + 1)
    ages, chained, fresh = (np.concatenate(x) for x in (ages, chained, fresh))
    out = {"frames": int(len(ages)), "bins": []}
    for lo, hi in AGE_BINS:
        sel = (ages >= lo) & (ages < hi) & np.isfinite(chained) & np.isfinite(fresh)
        if sel.any():
            out["bins"].append({"ages": [lo, hi - 1], "frames": int(sel.sum()),
                                "fg_ari_chained": float(chained[sel].mean()),
                                "fg_ari_fresh": float(fresh[sel].mean())})
    return out


def fit(trainer, config, d, steps: int, seed: int) -> list[dict]:
    """Train a fresh world model on 90% of ``d`` and evaluate it on the rest."""
    n = len(d["obs"])
    perm = np.random.default_rng(seed).permutation(n)
    cut = int(0.9 * n)
    fields = ("obs", "action", "reward", "next_obs", "terminated")

    def rows(idx):
        return Transition(**{f: jnp.asarray(d[f][idx]) for f in fields})

    train, held = rows(perm[:cut]), rows(perm[cut:])
    held_static = jnp.asarray(d["static"][perm[cut:]])
    models, shared = trainer.models, config.shared_world_model
    wm, _, _ = init_params(models, jax.random.key(seed), train.obs[:1], shared)
    opt_state = _adam(config.lr_world_model).init(wm)
    batch_size, chunk = config.batch_size, max(1, steps // 10)

    def loss_fn(params, batch):
        return world_model_loss(params, batch, models, config.beta_transition,
                                config.beta_reward, shared)

    @jax.jit
    def run(wm, opt_state, key):
        def body(carry, k):
            wm, opt_state = carry
            idx = jax.random.randint(k, (batch_size,), 0, cut)
            batch = jax.tree.map(lambda x: x[idx], train)
            wm, opt_state, _ = _adam_step(loss_fn, wm, opt_state, batch)
            return (wm, opt_state), None
        (wm, opt_state), _ = jax.lax.scan(body, (wm, opt_state), jax.random.split(key, chunk))
        return wm, opt_state

    @jax.jit
    def held_out(wm):
        _, metrics = loss_fn(wm, held)
        # Per-row transition errors of the model and of copying, split static / moving.
        one = jax.tree.map(lambda x: x[0], wm) if not shared else wm
        _, next_z = predict(models, one, held.obs, action_vector(models, held.action))
        err = jnp.sum(jnp.square(next_z - held.next_obs), axis=(-2, -1))
        copy = jnp.sum(jnp.square(held.next_obs - held.obs), axis=(-2, -1))
        w = held_static.astype(jnp.float32)

        def split(x):
            return (jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1),
                    jnp.sum(x * (1 - w)) / jnp.maximum(jnp.sum(1 - w), 1))

        (metrics["transition_loss_static"], metrics["transition_loss_moving"]) = split(err)
        (metrics["copy_loss_static"], metrics["copy_loss_moving"]) = split(copy)
        return metrics

    curve, key = [], jax.random.key(seed + 1)
    for i in range(10):
        key, k = jax.random.split(key)
        wm, opt_state = run(wm, opt_state, k)
        metrics = held_out(wm)
        row = {"fit_steps": (i + 1) * chunk,
               **{name: float(v) for name, v in metrics.items()}}
        row["learned_fraction"] = 1.0 - row["transition_loss"] / row["transition_copy_loss"]
        curve.append(row)
        print(f"  fit {row['fit_steps']:>6}: held-out transition {row['transition_loss']:.4f} "
              f"(copy {row['transition_copy_loss']:.4f}, learned "
              f"{row['learned_fraction']:.3f}; static {row['transition_loss_static']:.4f} of "
              f"{row['copy_loss_static']:.4f}, moving {row['transition_loss_moving']:.4f} of "
              f"{row['copy_loss_moving']:.4f}), reward {row['reward_loss']:.4f}", flush=True)
    return curve


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m experiments.slot_dynamics",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--obs", default="slots", choices=("slots", "state"))
    parser.add_argument("--steps", type=int, default=4096,
                        help="random-policy transitions to collect (rounded up to whole "
                        "vectorised steps)")
    parser.add_argument("--fit-steps", type=int, default=0,
                        help="world-model updates to fit on them (0: none)")
    parser.add_argument("--repeat", type=int, default=0,
                        help="slots: re-encode 64 unchanged frames this many times from their "
                        "own previous slots and report each step's change (0: skip)")
    parser.add_argument("--fresh-scheme", action="store_true",
                        help="slots: also measure z_t from fresh slots at every step, z_(t+1) "
                        "from z_t (the other reading of the paper's pre-initialisation)")
    parser.add_argument("--chain-ari", type=int, default=0, metavar="STEPS",
                        help="slots: FG-ARI along the slot chain over STEPS random-policy "
                        "steps of 32 environments, by steps since the episode began (0: skip)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a TrainConfig field (repeatable)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be positive, got {args.steps}")
    if args.repeat and args.obs != "slots":
        parser.error(f"--repeat {args.repeat} re-encodes frames: it needs --obs slots, "
                     f"not --obs {args.obs}")
    if args.chain_ari and args.obs != "slots":
        parser.error(f"--chain-ari scores slot attention: it needs --obs slots, not --obs "
                     f"{args.obs}")
    if args.fresh_scheme and args.obs != "slots":
        parser.error(f"--fresh-scheme encodes frames: it needs --obs slots, not --obs {args.obs}")
    if args.fit_steps < 0:
        parser.error(f"--fit-steps must be 0 or more, got {args.fit_steps}")
    args.overrides = parse_overrides(args.set, parser.error)
    trainer, config, data = collect(args)
    stats = change_stats(data)
    for name, value in stats.items():
        print(f"{name:>30}: {value}")
    result = {
        "command": "python -m experiments.slot_dynamics " + " ".join(
            sys.argv[1:] if argv is None else argv),
        "date": datetime.date.today().isoformat(),
        "device": str(jax.devices()[0].device_kind),
        "task": config.task, "obs": args.obs, "preset": args.preset, "seed": args.seed,
        "num_slots": trainer.num_slots, "slot_dim": trainer.slot_dim,
        "change": stats,
    }
    if args.repeat:
        result["repeat_change"] = repeat_encoding(trainer, data, args.repeat)
        print("change per re-encoding of an unchanged frame:",
              " ".join(f"{v:.3f}" for v in result["repeat_change"]))
    if args.fresh_scheme:
        result["fresh_scheme"] = fresh_scheme(trainer, data, args.seed)
        for name, value in result["fresh_scheme"].items():
            print(f"{'fresh scheme ' + name:>42}: {value}")
    if args.chain_ari:
        result["chain_fg_ari"] = chain_fg_ari(trainer, args.chain_ari, 32, args.seed)
        for row in result["chain_fg_ari"]["bins"]:
            print(f"FG-ARI at chain ages {row['ages'][0]}-{row['ages'][1]} ({row['frames']} "
                  f"frames): chained {row['fg_ari_chained']:.3f}, fresh "
                  f"{row['fg_ari_fresh']:.3f}")
    if args.fit_steps:
        result["fit"] = fit(trainer, config, data, args.fit_steps, args.seed)
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
