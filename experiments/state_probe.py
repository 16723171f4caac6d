"""Do the frozen slots carry the state the task needs? A probe from slots to every object's
grid cell, with the agent's own relational trunk:

    python -m experiments.state_probe [--task navigation5x5] [--preset paper]
        [--steps 1024] [--fit-steps 3000] [--batch-size 128] [--hidden 256]
        [--held-out-envs 2] [--train-envs N ...] [--fresh] [--set FIELD=VALUE ...]
        [--seed 0] [--out FILE.json]

The trainer's own environment step (``Trainer.env_step``: ``num_envs`` Shapes2D
environments, the uniform random policy, the frozen SLATE's slots chained from step to step
as in training) runs ``--steps`` vectorised steps. After each it keeps the slots of the new
frames and the ground truth of the same states (``object_features``: each object's row,
column and in-play flag). For every object the label is its cell, ``row * width + col``, or
``width ** 2`` once it has left the game.

A probe of ROCA's actor shape then learns to read the labels: a GNN on the complete graph of
slots (``networks.GNN``, ``--hidden`` wide, three layers, mean over slots), then an MLP of one
hidden layer to ``n_objects x (width ** 2 + 1)`` logits, trained with cross-entropy and Adam
(3e-4). The slot order carries no identity, so the probe must tell objects apart by what their
slots hold, as the agent must. Rows:

- ``slots``: the chained slots the agent reads;
- ``fresh`` (with ``--fresh``): the same frames encoded from fresh random slots, SLATE's
  trained use;
- ``object_vectors``: the ground-truth object vectors (ROCA:state's input), the probe's own
  ceiling.

The last ``--held-out-envs`` environments are held out whole (their frames are correlated in
time with nothing in training). Reported on them, at ten points of the fit: the share of
in-play objects whose cell is right, the share of the in-play flags right, and the share of
frames with every object right; beside them the majority-cell rate, the level of a probe that
reads nothing. ``--train-envs N ...`` fits each input once per N, on the first N training
environments only, for a learning curve in the amount of data (default: all of them).
Shapes2D tasks only.
"""

from __future__ import annotations

import argparse
import datetime
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from experiments.common import write_result
from roca_jax.cli import parse_overrides
from roca_jax.config import make_config
from roca_jax.networks import GNN, MLP
from roca_jax.trainer import make_train


class CellProbe(nn.Module):
    """``z [batch, K, D] -> logits [batch, n_objects, classes]``: GNN, mean over slots, MLP."""

    n_objects: int
    classes: int
    hidden: int = 256

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        pooled = GNN(self.hidden, self.hidden, 3, name="gnn")(z, None, mean_over_slots=True)
        logits = MLP([self.hidden], self.n_objects * self.classes, name="head")(nn.relu(pooled))
        return logits.reshape(*z.shape[:-2], self.n_objects, self.classes)


def labels_of(features: np.ndarray, width: int) -> np.ndarray:
    """``object_features [..., n, 3 + n]`` (row and column scaled to [0, 1], in-play flag) ->
    int labels ``[..., n]``: the cell ``row * width + col`` in play, ``width ** 2`` out."""
    cells = np.rint(features[..., :2] * (width - 1)).astype(np.int32)
    cell = cells[..., 0] * width + cells[..., 1]
    return np.where(features[..., 2] > 0.5, cell, width * width).astype(np.int32)


def collect(args):
    """``(slots [S, E, K, D], fresh slots or None, object vectors [S, E, n, F], width)``:
    the state after each of ``--steps`` vectorised random-policy steps."""
    config = make_config(args.task, args.preset, obs_mode="slots", buffer_size=1024,
                         prefill_steps=1024, **args.overrides)
    trainer = make_train(config)
    if not hasattr(trainer.env, "width"):
        raise SystemExit(f"error: the state probe reads Shapes2D grid cells; task "
                         f"{config.task!r} is not a Shapes2D task")
    runner, key = jax.jit(trainer.start)(jax.random.key(args.seed), config)
    space = trainer.env.action_space(trainer.env_params)
    n = config.num_envs

    def body(runner, k):
        k_act, k_step, k_fresh = jax.random.split(k, 3)
        actions = jax.vmap(space.sample)(jax.random.split(k_act, n))
        runner, _ = trainer.env_step(runner, actions, k_step)
        out = {"slots": runner.slots, "state": trainer.state_slots(runner.env_state)}
        if args.fresh:
            frames = jax.vmap(trainer.env.render, in_axes=(0, None))(runner.env_state,
                                                                    trainer.env_params)
            out["fresh"] = trainer.observe(k_fresh, frames)
        return runner, out

    @jax.jit
    def run(runner, keys):
        return jax.lax.scan(body, runner, keys)[1]

    out = jax.device_get(run(runner, jax.random.split(key, args.steps)))
    return out, trainer.env.width, config


def fit(x_train, y_train, x_test, y_test, args, classes: int) -> list[dict]:
    """Train a fresh :class:`CellProbe`; held-out scores at ten points of the fit."""
    n_objects = y_train.shape[-1]
    probe = CellProbe(n_objects, classes, args.hidden)
    params = probe.init(jax.random.key(args.seed + 1), jnp.asarray(x_train[:1]))
    opt = optax.adam(3e-4)
    opt_state = opt.init(params)

    def loss_fn(p, x, y):
        logits = probe.apply(p, x)
        return optax.softmax_cross_entropy_with_integer_labels(logits, y).mean()

    @jax.jit
    def step(p, s, x, y):
        loss, g = jax.value_and_grad(loss_fn)(p, x, y)
        updates, s = opt.update(g, s, p)
        return optax.apply_updates(p, updates), s, loss

    @jax.jit
    def predict(p, x):
        return jnp.argmax(probe.apply(p, x), axis=-1)

    rng = np.random.default_rng(args.seed)
    out_cell = classes - 1
    in_play = y_test != out_cell
    rows = []
    marks = {int(round(args.fit_steps * (i + 1) / 10)) for i in range(10)}
    for i in range(1, args.fit_steps + 1):
        idx = rng.integers(0, len(x_train), args.batch_size)
        params, opt_state, loss = step(params, opt_state, jnp.asarray(x_train[idx]),
                                       jnp.asarray(y_train[idx]))
        if i in marks:
            pred = np.concatenate([np.asarray(predict(params, jnp.asarray(x_test[j:j + 1024])))
                                   for j in range(0, len(x_test), 1024)])
            right = pred == y_test
            rows.append({"fit_step": i, "train_loss": float(loss),
                         "cell_accuracy": float(right[in_play].mean()),
                         "in_play_accuracy": float(((pred != out_cell) == in_play).mean()),
                         "frames_all_right": float(right.all(axis=-1).mean())})
            print(f"    {i:6d} fit steps: loss {float(loss):.4f}, cells right "
                  f"{rows[-1]['cell_accuracy']:.4f}, frames all right "
                  f"{rows[-1]['frames_all_right']:.4f}", flush=True)
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--steps", type=int, default=1024,
                        help="vectorised random-policy steps (num_envs frames each)")
    parser.add_argument("--fit-steps", type=int, default=3000)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--held-out-envs", type=int, default=2)
    parser.add_argument("--train-envs", type=int, nargs="+", default=None, metavar="N",
                        help="fit on the first N training environments (each N a fit)")
    parser.add_argument("--fresh", action="store_true",
                        help="also probe the same frames encoded from fresh random slots")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a TrainConfig field over the preset's (repeatable)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    for name in ("steps", "fit_steps", "batch_size", "hidden"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got "
                         f"{getattr(args, name)}")
    args.overrides = parse_overrides(args.set, parser.error)
    data, width, config = collect(args)
    if not 1 <= args.held_out_envs < config.num_envs:
        parser.error(f"--held-out-envs must be in 1..{config.num_envs - 1} (the task runs "
                     f"{config.num_envs} environments), got {args.held_out_envs}")
    split = config.num_envs - args.held_out_envs
    train_envs = args.train_envs or [split]
    bad = [n for n in train_envs if not 1 <= n <= split]
    if bad:
        parser.error(f"--train-envs {bad[0]}: must be in 1..{split} (the environments not held "
                     f"out)")
    classes = width * width + 1
    labels = labels_of(data["state"], width)  # [S, E, n]

    def rows_of(x, n=split):  # [S, E, ...] -> (first n environments' rows, held-out rows)
        return (x[:, :n].reshape(-1, *x.shape[2:]), x[:, split:].reshape(-1, *x.shape[2:]))

    y_train, y_test = rows_of(labels)
    in_play = y_test != classes - 1
    majority = np.bincount(y_train[y_train != classes - 1], minlength=classes).argmax()
    result = {
        "experiment": "state_probe", "device": jax.devices()[0].device_kind,
        "jax": jax.__version__, "date": datetime.date.today().isoformat(),
        "command": "python -m experiments.state_probe " + " ".join(
            sys.argv[1:] if argv is None else argv),
        "task": config.task, "preset": args.preset, "overrides": args.overrides,
        "num_envs": config.num_envs, "steps": args.steps, "fit_steps": args.fit_steps,
        "batch_size": args.batch_size, "hidden": args.hidden,
        "train_frames": int(len(y_train)), "held_out_frames": int(len(y_test)),
        "held_out_envs": args.held_out_envs, "width": width, "classes": classes,
        "majority_cell_accuracy": float((y_test[in_play] == majority).mean()),
        "in_play_share": float(in_play.mean()), "fits": [],
    }
    inputs = ["slots"] + (["fresh"] if args.fresh else []) + ["state"]
    for name in inputs:
        label = "object_vectors" if name == "state" else name
        x = np.asarray(data[name], np.float32)
        for n in train_envs:
            print(f"  {label}, {n} training environments:", flush=True)
            (x_train, x_test), y_n = rows_of(x, n), rows_of(labels, n)[0]
            result["fits"].append({"input": label, "train_envs": n,
                                   "train_frames": int(len(y_n)),
                                   "rows": fit(x_train, y_n, x_test, y_test, args, classes)})
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
