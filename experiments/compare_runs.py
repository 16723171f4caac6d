"""Compare finished training runs: one figure of their evaluation curves and a ranked table.

    python -m experiments.compare_runs RUN_DIR [RUN_DIR ...] --out DIR
        [--metric eval_return] [--label RUN_DIR=NAME] [--title TEXT]
        [--seed N] [--max-steps STEPS]

Each ``RUN_DIR`` is a folder written by ``python -m roca_jax.train`` (``config.json`` and
``metrics.jsonl``); a run with several seeds gives mean +- std over its seeds, a sweep one
curve per grid point. Writes ``DIR/comparison.png`` (the curves), ``DIR/comparison.json``
(per curve: ALGO, task, observations, seeds, the final and the best mean with the final
standard deviation, at the last logged step) and ``DIR/comparison.md`` (the same as a table,
best final mean first). ``--seed N`` keeps only seed N of every run (one-seed probes against
the same seed of a several-seed run); ``--max-steps`` drops evaluations past that step, so
runs of different lengths end at the same point. This is how the paper's ablation figure on
Navigation5x5 is drawn from the runs of ``make train ALGO=...`` (``experiments/results/NOTES.md``
lists the commands).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from roca_jax.run_log import group_by_point, mean_std_by_step, save_figure


def load_run(run_dir: str) -> tuple[dict, list[dict]]:
    """``(saved config.json, metrics rows)`` of a training run folder; ``ValueError`` naming
    what is missing."""
    config_path = os.path.join(run_dir, "config.json")
    metrics_path = os.path.join(run_dir, "metrics.jsonl")
    for path in (config_path, metrics_path):
        if not os.path.isfile(path):
            raise ValueError(f"{run_dir} is not a training run folder: {path} is missing")
    with open(config_path) as f:
        saved = json.load(f)
    with open(metrics_path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if not rows:
        raise ValueError(f"{metrics_path} holds no evaluation yet")
    return saved, rows


def summarise(rows: list[dict], metric: str) -> dict:
    """Per step, mean and std over seeds of ``metric``; the final (last step) and best mean."""
    steps = sorted({r["env_steps"] for r in rows})
    mean, std = mean_std_by_step(rows, metric, steps)
    means, stds = mean.tolist(), std.tolist()
    return {"steps": steps, "mean": means, "std": stds, "final_step": steps[-1],
            "final_mean": means[-1], "final_std": stds[-1], "best_mean": max(means),
            "seeds": sum(r["env_steps"] == steps[-1] for r in rows)}


def curves(run_dirs: list[str], metric: str, labels: dict[str, str], seed: int | None = None,
           max_steps: float | None = None) -> list[dict]:
    out = []
    for run_dir in run_dirs:
        saved, rows = load_run(run_dir)
        config = saved["config"]
        if seed is not None:
            seeds = sorted({int(r.get("seed", 0)) for r in rows})
            rows = [r for r in rows if int(r.get("seed", 0)) == seed]
            if not rows:
                raise ValueError(f"{run_dir} has no seed {seed}; it has seeds {seeds}")
        if max_steps is not None:
            first = min(r["env_steps"] for r in rows)
            rows = [r for r in rows if r["env_steps"] <= max_steps]
            if not rows:
                raise ValueError(f"{run_dir} has no evaluation at or before --max-steps="
                                 f"{max_steps:g}; its first is at {first:g}")
        if not all(metric in r for r in rows):
            raise ValueError(f"{run_dir} does not log {metric!r}")
        swept = list(saved.get("sweep", {}))
        for point, group in group_by_point(rows, swept).items():
            name = labels.get(run_dir, config.get("algo", os.path.basename(run_dir)))
            out.append({"label": f"{name} {point}".strip(), "run_dir": run_dir,
                        "algo": config.get("algo"), "task": config.get("task"),
                        "obs_mode": config.get("obs_mode"), **summarise(group, metric)})
    return out


def plot(results: list[dict], metric: str, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for i, r in enumerate(results):
        mean, std = np.array(r["mean"]), np.array(r["std"])
        seeds = f"{r['seeds']} seed" + ("" if r["seeds"] == 1 else "s")
        ax.plot(r["steps"], mean, color=f"C{i % 10}", label=f"{r['label']} ({seeds})")
        ax.fill_between(r["steps"], mean - std, mean + std, color=f"C{i % 10}", alpha=0.15)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def table(results: list[dict], metric: str) -> str:
    ranked = sorted(results, key=lambda r: -r["final_mean"])
    lines = [f"| rank | run | task | obs | seeds | steps | final {metric} | best mean |",
             "|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(ranked, 1):
        lines.append(f"| {i} | {r['label']} | {r['task']} | {r['obs_mode']} | {r['seeds']} | "
                     f"{r['final_step']:,.0f} | {r['final_mean']:.3f} +- {r['final_std']:.3f} | "
                     f"{r['best_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--out", required=True, help="folder for the figure and the tables")
    parser.add_argument("--metric", default="eval_return",
                        help="logged metric to compare (eval_return, eval_success, ...)")
    parser.add_argument("--label", action="append", default=[], metavar="RUN_DIR=NAME")
    parser.add_argument("--title", default=None)
    parser.add_argument("--seed", type=int, default=None,
                        help="keep only this seed of every run")
    parser.add_argument("--max-steps", type=float, default=None,
                        help="drop evaluations after this many environment steps")
    args = parser.parse_args(argv)
    labels = {}
    for item in args.label:
        run_dir, sep, name = item.partition("=")
        if not sep or run_dir not in args.run_dirs:
            parser.error(f"--label {item!r}: expected RUN_DIR=NAME with one of the run folders")
        labels[run_dir] = name
    try:
        results = curves(args.run_dirs, args.metric, labels, args.seed, args.max_steps)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    os.makedirs(args.out, exist_ok=True)
    tasks = sorted({str(r["task"]) for r in results})
    title = args.title or f"{', '.join(tasks)}: {args.metric} (mean +- std over seeds)"
    plot(results, args.metric, os.path.join(args.out, "comparison.png"), title)
    with open(os.path.join(args.out, "comparison.json"), "w") as f:
        json.dump({"metric": args.metric, "runs": results}, f, indent=2)
    text = table(results, args.metric)
    with open(os.path.join(args.out, "comparison.md"), "w") as f:
        f.write(f"{title}\n\n{text}")
    print(text, end="")
    return results


if __name__ == "__main__":
    main()
