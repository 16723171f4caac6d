"""Metrics of a run: one JSON line per evaluation and seed, TensorBoard scalars per seed, and a
PNG of the evaluation curve (mean and standard deviation over seeds)."""

from __future__ import annotations

import json
import os

import numpy as np


class RunLog:
    def __init__(self, run_dir: str, num_seeds: int):
        from tensorboardX import SummaryWriter

        self.run_dir = run_dir
        self.path = os.path.join(run_dir, "metrics.jsonl")
        self._writers = [SummaryWriter(os.path.join(run_dir, "tb", f"seed{s}"))
                         for s in range(num_seeds)]

    def write(self, chunk: int, metrics: dict[str, np.ndarray]) -> None:
        """``metrics``: name -> ``[num_seeds]`` array for one evaluation."""
        with open(self.path, "a") as f:
            for seed, writer in enumerate(self._writers):
                row = {k: float(v[seed]) for k, v in metrics.items()}
                row.update(chunk=chunk, seed=seed)
                f.write(json.dumps(row) + "\n")
                step = int(row["env_steps"])
                for name, value in row.items():
                    if name not in ("chunk", "seed", "env_steps"):
                        writer.add_scalar(name, value, step)
                writer.flush()

    def rows(self) -> list[dict]:
        if not os.path.exists(self.path):
            return []
        with open(self.path) as f:
            return [json.loads(line) for line in f if line.strip()]

    def truncate(self, last_chunk: int) -> None:
        """Drop rows after ``last_chunk`` (written after the checkpoint a resume starts from)."""
        rows = [r for r in self.rows() if r["chunk"] <= last_chunk]
        with open(self.path, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)

    def close(self) -> None:
        for w in self._writers:
            w.close()


def plot_curve(rows: list[dict], path: str, title: str, baseline: float | None = None) -> None:
    """Evaluation returns (greedy, and sampled where logged) against environment steps, mean +-
    std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = sorted({r["env_steps"] for r in rows})
    fig, ax = plt.subplots(figsize=(6, 4))
    curves = [("eval_return", "greedy evaluation return"),
              ("eval_return_sampled", "sampled-policy evaluation return")]
    for key, label in curves:
        if not all(key in r for r in rows):
            continue
        by_step = {s: [r[key] for r in rows if r["env_steps"] == s] for s in steps}
        mean = np.array([np.mean(by_step[s]) for s in steps])
        std = np.array([np.std(by_step[s]) for s in steps])
        ax.plot(steps, mean, label=label)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.3)
    if baseline is not None:
        ax.axhline(baseline, color="gray", linestyle="--", label="uniform random policy")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
