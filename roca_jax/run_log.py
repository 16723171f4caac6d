"""Metrics of a run: one JSON line per evaluation and seed, TensorBoard scalars per seed, and a
PNG of the evaluation curve (mean and standard deviation over seeds)."""

from __future__ import annotations

import json
import os

import numpy as np


class RunLog:
    """``tags``: per vmapped member, what identifies it in each row (its ``seed`` and, in a
    sweep, the swept fields' values); default: member ``s`` is seed ``s``."""

    def __init__(self, run_dir: str, num_members: int, tags: list[dict] | None = None):
        self.run_dir = run_dir
        self.path = os.path.join(run_dir, "metrics.jsonl")
        self.tags = tags or [{"seed": s} for s in range(num_members)]
        self._writers: list | None = None  # opened by the first write
        self._purge_step: int | None = None

    def _open_writers(self) -> list:
        """One TensorBoard writer per member, each in a new event file (a unique suffix:
        writers opened within the same second would share a name and overwrite each other);
        after :meth:`truncate` of a resumed run, TensorBoard is told to hide the events the
        earlier files hold at the purge step or later (those after the last checkpoint)."""
        import uuid

        from tensorboardX import SummaryWriter

        swept = len(self.tags[0]) > 1
        suffix = f".{uuid.uuid4().hex[:8]}"
        return [SummaryWriter(os.path.join(self.run_dir, "tb",
                                           _tb_name(tag) if swept else f"seed{m}"),
                              purge_step=self._purge_step, filename_suffix=suffix)
                for m, tag in enumerate(self.tags)]

    def write(self, chunk: int, metrics: dict[str, np.ndarray]) -> None:
        """``metrics``: name -> ``[num_members]`` array for one evaluation."""
        if self._writers is None:
            self._writers = self._open_writers()
        with open(self.path, "a") as f:
            for member, writer in enumerate(self._writers):
                row = {k: float(v[member]) for k, v in metrics.items()}
                row.update(chunk=chunk, **self.tags[member])
                f.write(json.dumps(row) + "\n")
                step = int(row["env_steps"])
                for name, value in row.items():
                    if name not in ("chunk", "env_steps") and name not in self.tags[member]:
                        writer.add_scalar(name, value, step)
                writer.flush()

    def rows(self) -> list[dict]:
        if not os.path.exists(self.path):
            return []
        with open(self.path) as f:
            return [json.loads(line) for line in f if line.strip()]

    def truncate(self, last_chunk: int) -> None:
        """Drop rows after ``last_chunk`` (written after the checkpoint a resume starts from),
        and from TensorBoard the points after the last row kept: the next writes go to new
        event files that tell TensorBoard to hide every earlier point past it, so a resumed
        run's curves have each point once.
        ``last_chunk < 0``: a new run, nothing kept."""
        rows = [r for r in self.rows() if r["chunk"] <= last_chunk]
        with open(self.path, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
        if last_chunk >= 0:
            self.close()
            self._purge_step = int(max((r["env_steps"] for r in rows), default=-1)) + 1

    def close(self) -> None:
        for w in self._writers or ():
            w.close()
        self._writers = None


def _tb_name(tag: dict) -> str:
    return "_".join(f"{k}{v}" for k, v in tag.items())


def group_by_point(rows: list[dict], swept: list[str]) -> dict[str, list[dict]]:
    """Rows per grid point of a sweep (label ``"field=value ..."``), in first-seen order;
    one group ``""`` holding every row without a sweep."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        label = " ".join(f"{k}={r[k]:g}" for k in swept)
        groups.setdefault(label, []).append(r)
    return groups


def mean_std_by_step(rows: list[dict], key: str, steps) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over the rows (seeds) of ``key`` at each of ``steps`` (``env_steps``)."""
    by_step = {s: [r[key] for r in rows if r["env_steps"] == s] for s in steps}
    return (np.array([np.mean(by_step[s]) for s in steps]),
            np.array([np.std(by_step[s]) for s in steps]))


def _band(ax, group, key, steps, style, color, name):
    """Mean +- std over the group's rows (seeds) of ``key`` per step; False if not logged."""
    if not all(key in r for r in group):
        return False
    mean, std = mean_std_by_step(group, key, steps)
    ax.plot(steps, mean, style, color=color, label=name)
    ax.fill_between(steps, mean - std, mean + std, alpha=0.2, color=color)
    return True


def save_figure(fig, path: str, dpi: int = 100) -> None:
    """Write a matplotlib figure as a PNG of at most 256 colours, without dithering: the same
    plot to the eye at about 40% of the RGBA file's bytes (202 KB against 85 KB for an Object
    Reaching ``eval_curve.png``). Results travel to the GPU machine with every call, within
    the device tool's 64 MiB, and the repository holds about a hundred such figures."""
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    palette_png(buffer, path)


def palette_png(source, path: str) -> None:
    """Re-encode the image ``source`` (a path or an open binary file) as :func:`save_figure`
    writes figures, to ``path`` (which may be ``source``): for plots saved before it."""
    from PIL import Image

    with Image.open(source) as image:
        palette = image.convert("RGB").quantize(
            colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    palette.save(path, optimize=True)


def plot_curve(rows: list[dict], path: str, title: str, baseline: float | None = None,
               swept: list[str] = ()) -> None:
    """Evaluation returns (greedy, and sampled where logged) against environment steps, mean
    +- std over seeds; one pair of curves per grid point of a sweep (fields ``swept``). Where
    success rates are logged, a second panel shows them (greedy, sampled, and with unseen
    distractor colours for Object Reaching), in the style of the SLATE ``curves.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    success = bool(rows) and all("eval_success" in r for r in rows)
    fig, axes = plt.subplots(1, 2 if success else 1, figsize=(13 if success else 7, 4.5),
                             squeeze=False)
    ax, ax_success = axes[0, 0], (axes[0, 1] if success else None)
    curves = [("eval_return", "greedy", "-"), ("eval_return_sampled", "sampled", ":")]
    rates = [("eval_success", "greedy", "-"), ("eval_success_sampled", "sampled", ":"),
             ("eval_success_unseen", "greedy, unseen distractor colours", "--")]
    for g, (label, group) in enumerate(group_by_point(rows, list(swept)).items()):
        steps = sorted({r["env_steps"] for r in group})
        suffix = f", {label}" if label else ""
        for key, mode, style in curves:
            _band(ax, group, key, steps, style, f"C{g}", f"{mode} evaluation return{suffix}")
        if success:
            for key, mode, style in rates:
                _band(ax_success, group, key, steps, style, f"C{g}", f"{mode}{suffix}")
    if baseline is not None:
        ax.axhline(baseline, color="gray", linestyle="--", label="uniform random policy")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title("evaluation return (mean +- std over seeds)")
    ax.legend(fontsize=7)
    if success:
        ax_success.set_ylim(-0.02, 1.02)
        ax_success.set_xlabel("environment steps")
        ax_success.set_ylabel("success rate")
        ax_success.set_title("evaluation success rate")
        ax_success.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
