"""The evaluation lines a ``python -m roca_jax.train`` run printed, as numbers and a PNG, for a
run whose folder did not come back from the device (only its printed log did):

    python -m experiments.transcribe_train_log RECORD_DIR [--title TEXT] [--baseline R]

reads ``RECORD_DIR/log.txt`` and writes ``curve.json`` (per evaluation: environment steps per
seed, steps/s, the greedy return and success as mean and standard deviation over seeds, and
the means of the sampled return, the training return and alpha) and ``eval_curve.png`` beside
it. The log prints three decimals and no per-seed values; ``metrics.jsonl`` has both.
"""

from __future__ import annotations

import argparse
import json
import os
import re

from roca_jax.run_log import save_figure

#: A training log's progress line: environment steps and steps/s (both with thousands commas).
PROGRESS = re.compile(r"\]\s+([\d,]+) steps\s+([\d,]+) steps/s")
_EVAL = re.compile(r"eval return ([-+\d.]+) \+- ([\d.]+)\s+success ([\d.]+) \+- ([\d.]+).*?"
                   r"sampled ([-+\d.]+)\s+train return ([-+\d.]+)\s+alpha ([\d.]+)")


def parse(lines: list[str]) -> list[dict]:
    """One row per progress line followed by its evaluation line (a run without a sweep)."""
    rows = []
    for first, second in zip(lines, lines[1:], strict=False):
        progress, ev = PROGRESS.search(first), _EVAL.search(second)
        if progress and ev:
            rows.append({
                "env_steps": int(progress[1].replace(",", "")),
                "steps_per_s": int(progress[2].replace(",", "")),
                "eval_return_mean": float(ev[1]), "eval_return_std": float(ev[2]),
                "eval_success_mean": float(ev[3]), "eval_success_std": float(ev[4]),
                "eval_return_sampled_mean": float(ev[5]), "train_return_mean": float(ev[6]),
                "alpha_mean": float(ev[7]),
            })
    return rows


def plot(rows: list[dict], path: str, title: str, baseline: float | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["env_steps"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, name, label in ((axes[0], "eval_return", "return"),
                            (axes[1], "eval_success", "greedy success rate")):
        mean = [r[f"{name}_mean"] for r in rows]
        std = [r[f"{name}_std"] for r in rows]
        ax.plot(x, mean, "-o", ms=3, label="greedy, mean +- std over seeds")
        ax.fill_between(x, [m - s for m, s in zip(mean, std, strict=True)],
                        [m + s for m, s in zip(mean, std, strict=True)], alpha=0.25)
        ax.set_xlabel("environment steps per seed")
        ax.set_ylabel(label)
    axes[0].plot(x, [r["eval_return_sampled_mean"] for r in rows], ":", label="sampled, mean")
    if baseline is not None:
        axes[0].axhline(baseline, color="gray", lw=0.8, ls="--", label="uniform random policy")
    axes[0].legend(fontsize=7)
    axes[1].set_ylim(0, 1)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("record_dir")
    parser.add_argument("--title", default="")
    parser.add_argument("--baseline", type=float, default=None,
                        help="the uniform random policy's return, drawn as a line")
    args = parser.parse_args(argv)
    log = os.path.join(args.record_dir, "log.txt")
    if not os.path.exists(log):
        parser.error(f"no log.txt in {args.record_dir}")
    with open(log) as f:
        rows = parse(f.read().splitlines())
    if not rows:
        parser.error(f"{log} holds no evaluation lines of roca_jax.train")
    with open(os.path.join(args.record_dir, "curve.json"), "w") as f:
        json.dump(rows, f, indent=1)
    plot(rows, os.path.join(args.record_dir, "eval_curve.png"), args.title, args.baseline)
    print(f"{len(rows)} evaluations, last at {rows[-1]['env_steps']:,} steps")
    return rows


if __name__ == "__main__":
    main()
