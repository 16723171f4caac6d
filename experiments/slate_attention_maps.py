"""Per-slot attention maps of a pre-trained SLATE over a few held-out frames, as a PNG (the
paper's appendix figure).

    python -m experiments.slate_attention_maps --task navigation5x5 [--run-dir D]
        [--frames 4] [--out experiments/results/slate_<task>_attention.png]

Rows are held-out frames (the validation split that pre-training evaluates on). Columns: the
frame as the encoder sees it (resized to the model resolution), the segmentation given by
the attention argmax at image resolution (one colour per slot) with the frame's FG-ARI, the
ground-truth object ids (background black), then one column per slot showing
``frame * attention + (1 - attention)``: the pixels the slot attends to in their colours, the
rest fading to white.
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from roca_jax.fg_ari import fg_ari
from roca_jax.pretrain import find_checkpoint, load_params, load_val_frames
from roca_jax.slate import attention_labels, encode_jit, preprocess

#: Colours of slots 0..9 in the segmentation column (ids beyond repeat).
PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
                    (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127),
                    (188, 189, 34), (23, 190, 207)], np.uint8)


def attention_figure(run_dir: str, num_frames: int, data_root: str, out: str) -> dict:
    config, params = load_params(run_dir)
    data = load_val_frames(config, data_root)
    idx = np.linspace(0, len(data) - 1, num_frames).astype(int)
    frames = np.asarray(data.frames[idx])
    slots, maps = encode_jit(params, frames, jax.random.key(0), config=config,
                             return_attention=True)
    h, w = frames.shape[1:3]
    labels = np.asarray(attention_labels(maps, h, w))
    scores = [float("nan")] * num_frames
    if data.masks is not None:
        masks = np.asarray(data.masks[idx]).astype(np.int32)
        scores = np.asarray(fg_ari(jnp.asarray(labels), jnp.asarray(masks), config.num_slots,
                                   int(masks.max()) + 1)).tolist()
    images = np.asarray(preprocess(frames, config.resolution))
    maps = np.asarray(maps)[..., None]  # [N, K, R, R, 1]
    per_slot = images[:, None] * maps + (1.0 - maps)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = config.num_slots
    cols = 3 + k
    fig, axes = plt.subplots(num_frames, cols, figsize=(1.6 * cols, 1.7 * num_frames),
                             squeeze=False)
    for r in range(num_frames):
        truth = np.zeros_like(frames[r])
        if data.masks is not None:  # background black, object i + 1 in colour i
            ids = np.asarray(data.masks[idx[r]]).astype(int)
            truth = np.where(ids[..., None] > 0, PALETTE[(ids - 1) % len(PALETTE)], 0)
        row = [(images[r], "input"),
               (PALETTE[labels[r] % len(PALETTE)], f"argmax, FG-ARI {scores[r]:.2f}"),
               (truth.astype(np.uint8), "ground truth")]
        row += [(per_slot[r, s], f"slot {s}") for s in range(k)]
        for c, (img, title) in enumerate(row):
            ax = axes[r, c]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0 or c == 1:
                ax.set_title(title, fontsize=7)
    fig.suptitle(f"SLATE {config.task}: per-slot attention ({os.path.basename(run_dir)})",
                 fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"out": out, "fg_ari": scores, "slots": tuple(slots.shape)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--run-dir", default=None,
                        help="a pre-training run folder (default: found by task name)")
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    run_dir = args.run_dir or find_checkpoint(args.task)
    config, _ = load_params(run_dir)
    out = args.out or os.path.join("experiments", "results",
                                   f"slate_{config.task.lower()}_attention.png")
    result = attention_figure(run_dir, args.frames, args.data_root, out)
    print(f"wrote {out} (FG-ARI per frame: {', '.join(f'{s:.2f}' for s in result['fg_ari'])})")
    return result


if __name__ == "__main__":
    main()
