"""Copy a finished SLATE run into a compact folder to commit, e.g. under ``pretrained/slate``.

    python -m experiments.export_slate --run-dir D --to pretrained/slate/<Task>
        [--dtype float16|float32] [--data-root data/slate] [--eval-frames N] [--no-evaluate]
        [--overwrite]

Copies ``config.json``, ``summary.json``, ``metrics.jsonl`` and ``curves.png`` and writes the
newest parameters alone under ``params/`` in ``--dtype``: ``float16`` halves the size (an
Object Reaching SLATE's 5.4M parameters take 21.6 MB in float32, over the 20 MB a committed
checkpoint may take) and :func:`roca_jax.pretrain.load_params` restores them as float32.
Unless ``--no-evaluate``, both versions are evaluated on the run's held-out frames and the
metrics written to ``export.json`` in the new folder, so the rounding's cost is on record
(``--eval-frames N``: on about N held-out frames only, every time step of the first
environments of the collection, since a paper-size model takes minutes per thousand frames
on a CPU).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np

from roca_jax.checkpoint import Checkpointer
from roca_jax.pretrain import Pretrainer, evaluate, load_params, load_val_frames

FILES = ("config.json", "summary.json", "metrics.jsonl", "curves.png")
DTYPES = ("float16", "float32")


def export(run_dir: str, dest: str, dtype: str = "float16", overwrite: bool = False):
    """Write the compact copy of ``run_dir`` to ``dest``; returns the run's ``(config,
    params)`` as loaded (float32)."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype {dtype!r} is not one of {', '.join(DTYPES)}")
    for name in ("config.json", "summary.json"):
        if not os.path.isfile(os.path.join(run_dir, name)):
            raise FileNotFoundError(f"{run_dir} is not a finished SLATE run (no {name})")
    if os.path.exists(dest):
        if not overwrite:
            raise FileExistsError(f"{dest} exists; pass --overwrite to replace it")
        shutil.rmtree(dest)
    config, params = load_params(run_dir)
    if dtype == "float16":
        largest = max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(params))
        if largest >= float(np.finfo(np.float16).max):
            raise ValueError(f"a parameter of {run_dir} reaches {largest:g}, beyond float16's "
                             "range; export with --dtype float32")
    step = Checkpointer(os.path.join(run_dir, "params"), keep=1).latest_step()
    os.makedirs(dest)
    for name in FILES:
        if os.path.isfile(os.path.join(run_dir, name)):
            shutil.copy2(os.path.join(run_dir, name), os.path.join(dest, name))
    Checkpointer(os.path.join(dest, "params"), keep=1).save(
        step, jax.tree.map(lambda x: x.astype(dtype), params))
    return config, params


def folder_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path)
               for f in files)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--to", required=True, help="the new folder")
    parser.add_argument("--dtype", default="float16", choices=DTYPES)
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--eval-frames", type=int, default=None, metavar="N",
                        help="evaluate on about N held-out frames, every time step of the first "
                        "collection environments (default: all)")
    parser.add_argument("--no-evaluate", action="store_true")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    if args.eval_frames is not None and args.eval_frames < 2:
        parser.error(f"--eval-frames={args.eval_frames} must be at least 2")
    try:
        config, original = export(args.run_dir, args.to, args.dtype, args.overwrite)
    except (FileNotFoundError, FileExistsError, ValueError) as err:
        parser.error(str(err))
    dest = args.to
    result = {"run_dir": args.run_dir, "to": dest, "dtype": args.dtype,
              "params_bytes": folder_bytes(os.path.join(dest, "params")),
              "date": datetime.date.today().isoformat()}
    if not args.no_evaluate:
        data = load_val_frames(config, args.data_root)
        if args.eval_frames is not None and args.eval_frames < len(data):
            data = data.first_environments(args.eval_frames)
        result["eval_frames"] = len(data)
        trainer = Pretrainer(config)
        result["device"] = jax.devices()[0].device_kind
        result["original"] = evaluate(trainer, original, data, 10**9)
        result["exported"] = evaluate(trainer, load_params(dest)[1], data, 10**9)
        with open(os.path.join(dest, "export.json"), "w") as f:
            json.dump(result, f, indent=2)
    print(f"{args.run_dir} -> {dest}: parameters in {args.dtype}, "
          f"{result['params_bytes'] / 1e6:.1f} MB"
          + ("" if args.no_evaluate else
             f"; held-out FG-ARI {result['original']['fg_ari']:.4f} -> "
             f"{result['exported']['fg_ari']:.4f}, slots kept "
             f"{result['original']['slot_stability']:.3f} -> "
             f"{result['exported']['slot_stability']:.3f}"), flush=True)
    return result


if __name__ == "__main__":
    main()
