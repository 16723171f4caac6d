"""Held-out slot stability of a pre-trained SLATE for several pre-initialised iteration counts.

    python -m experiments.preinit_iterations [--task navigation5x5] [--run-dir D]
        [--iterations 1 2 3 5] [--data-root data/slate] [--out results.json]

For each count n, :func:`roca_jax.pretrain.evaluate` runs on the run's held-out frames with
``preinit_iterations=n``: frame t is encoded from a random start (the trained
``num_iterations``), frame t + 1 from frame t's slots with n iterations. It reports the
objects kept on their slot (``slot_stability``; the random-start baseline beside it) and the
FG-ARI of frame t, which n does not touch. The count that keeps the most objects is the one
to train ROCA with (``--set slate_preinit_iterations=n``).
"""

from __future__ import annotations

import argparse
import datetime
import os

import jax

from experiments.common import write_result
from roca_jax.pretrain import (
    Pretrainer,
    evaluate,
    find_checkpoint,
    load_params,
    load_val_frames,
)


def stability_by_iterations(run_dir: str, counts: list[int], data_root: str) -> list[dict]:
    config, params = load_params(run_dir)
    data = load_val_frames(config, data_root)
    rows = []
    for n in counts:
        c = config.replace(preinit_iterations=n).validate()
        v = evaluate(Pretrainer(c), params, data, 10**9)  # past the temperature schedule
        rows.append({"preinit_iterations": n, "slot_stability": v["slot_stability"],
                     "slot_stability_random": v["slot_stability_random"],
                     "fg_ari": v["fg_ari"]})
        print(f"  {n} iteration(s) from the previous slots: objects kept "
              f"{v['slot_stability']:.3f} (random start {v['slot_stability_random']:.3f}); "
              f"FG-ARI {v['fg_ari']:.4f}", flush=True)
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--run-dir", default=None,
                        help="SLATE run folder (default: the task's checkpoint, by name)")
    parser.add_argument("--iterations", type=int, nargs="+", default=[1, 2, 3, 5])
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    bad = [n for n in args.iterations if n < 1]
    if bad:
        parser.error(f"--iterations {bad}: each count must be at least 1")
    run_dir = args.run_dir or find_checkpoint(args.task)
    print(f"SLATE {run_dir}: slot stability by pre-initialised iterations", flush=True)
    rows = stability_by_iterations(run_dir, args.iterations, args.data_root)
    return write_result({"run_dir": run_dir, "device": jax.devices()[0].device_kind,
                         "date": datetime.date.today().isoformat(), "rows": rows}, args.out)


if __name__ == "__main__":
    main()
