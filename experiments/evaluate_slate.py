"""Held-out metrics of pre-trained SLATE encoders, beside the metric the paper's code logs.

    python -m experiments.evaluate_slate [--run-dirs D ...] [--task navigation5x5]
        [--preset paper|quick] [--data-root data/slate] [--out results.json]
        [--set FIELD=VALUE ...]

For each run folder (default: the task's checkpoint of ``--preset``, found by name), runs
:func:`roca_jax.pretrain.evaluate` on the run's held-out frames (collected first if absent)
and prints every metric: FG-ARI (also by the number of touching object pairs in a frame),
``ocrl_ari`` (the OCRL code's logged ``ari``,
:func:`roca_jax.fg_ari.ocrl_ari`, which for attention below 1.0 scores only the
foreground/background split), object purity, objects sharing a slot, slot stability.
``--set`` changes how the stored parameters are evaluated (one of :data:`EVAL_FIELDS`), e.g.
``--set conv_dtype=bfloat16`` for the encoder's convolutions in bfloat16 as
``--set slate_conv_dtype=bfloat16`` runs them in training, or ``--set val_frames=512`` for
fewer held-out frames (a smaller set of its own, collected when absent).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os

import jax

from experiments.common import write_result
from roca_jax.cli import parse_overrides
from roca_jax.pretrain import (
    Pretrainer,
    evaluate,
    find_checkpoint,
    load_params,
    load_val_frames,
)

#: The SlateConfig fields ``--set`` may change: how the parameters are run and on which
#: frames, not what they are.
EVAL_FIELDS = ("conv_dtype", "preinit_iterations", "num_iterations", "num_slots", "val_frames",
               "eval_batch")


class BadOverride(ValueError):
    """A ``--set`` that evaluation cannot take, named."""


def check_fields(overrides: dict) -> None:
    """:class:`BadOverride` naming a ``--set`` field not in :data:`EVAL_FIELDS`."""
    bad = sorted(set(overrides) - set(EVAL_FIELDS))
    if bad:
        raise BadOverride(f"--set {', '.join(bad)}: evaluation may change only "
                          f"{', '.join(EVAL_FIELDS)}")


def evaluate_run(run_dir: str, data_root: str, overrides: dict | None = None) -> dict:
    overrides = dict(overrides or {})
    check_fields(overrides)  # before anything loads
    config, params = load_params(run_dir)
    try:
        config = dataclasses.replace(config, **overrides).validate()
    except ValueError as err:  # a value its field does not take
        raise BadOverride(f"--set: {err}") from None
    data = load_val_frames(config, data_root)
    # past the temperature schedule
    metrics = evaluate(Pretrainer(config), params, data, 10**9, by_touching=True)
    return {"run_dir": run_dir, "task": config.task, "val_frames": len(data),
            "overrides": overrides, **metrics}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dirs", nargs="+", default=None,
                        help="SLATE run folders (default: the task's checkpoint, by name)")
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default=None,
                        help="with no --run-dirs: the checkpoint of this preset (default: the "
                        "paper's)")
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help=f"evaluate with a changed field, one of {', '.join(EVAL_FIELDS)}")
    args = parser.parse_args(argv)
    overrides = parse_overrides(args.set, parser.error)
    rows = []
    for run_dir in args.run_dirs or [find_checkpoint(args.task, args.preset)]:
        try:
            row = evaluate_run(run_dir, args.data_root, overrides)
        except BadOverride as err:
            parser.error(str(err))
        rows.append(row)
        print(f"{run_dir}: FG-ARI {row['fg_ari']:.4f} ({row['fg_ari_isolated']:.4f} on the "
              f"{row['frames_isolated']:.0%} of frames with no touching objects), the OCRL "
              f"code's ari "
              f"{row['ocrl_ari']:.4f}, object purity {row['object_purity']:.3f}, sharing a "
              f"slot {row['objects_sharing_a_slot']:.3f}, slots kept "
              f"{row['slot_stability']:.3f} (random start {row['slot_stability_random']:.3f}) "
              f"over the {sum(b['frames'] for b in row['fg_ari_by_touching'].values())} of "
              f"{row['val_frames']} held-out frames that have a next frame", flush=True)
        print("  by touching object pairs: " + ", ".join(
            f"{k}: {b['fg_ari']:.3f} ({b['frames']} frames)"
            for k, b in row["fg_ari_by_touching"].items()), flush=True)
    return write_result({"device": jax.devices()[0].device_kind,
                         "date": datetime.date.today().isoformat(), "rows": rows}, args.out)


if __name__ == "__main__":
    main()
