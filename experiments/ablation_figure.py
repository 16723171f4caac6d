"""The paper's ablation figure on Navigation5x5 from pixels, drawn from the committed runs:

    python -m experiments.ablation_figure [--results experiments/results] [--skip-missing]

Issue 7 asks for the eight arms of the paper's ablation figure (ROCA, ``sac_gnn_slate``,
``roca_no_tuning``, ``roca_no_action_edge``, ``roca_no_action_node``, ``sac_cnn``,
``sac_slate``, ``sac_wm_slate``) at 3 seeds each. This runs ``experiments.compare_runs`` on
their folders (:data:`ARMS`, under ``--results``) once per metric of :data:`METRICS`, the
greedy and the sampled evaluation's return and success (the two order the arms differently:
NOTES, session 50), into ``navigation5x5_ablation_pixels_paper_1M/comparison_METRIC/``
(``comparison.png``, ``.json`` and ``.md``).

An arm whose folder is missing or holds fewer than 3 seeds at its last evaluation stops the
figure with an error naming it, unless ``--skip-missing`` draws the others (the figure's
title then says how many arms it has).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from experiments import compare_runs

#: (folder under the results, label), in the legend's order.
ARMS = (
    ("navigation5x5_pixels_paper_h100_1M/merged", "ROCA"),
    ("navigation5x5_ablation_pixels_paper_1M/sac_gnn_slate", "SAC-GNN-SLATE"),
    ("navigation5x5_ablation_pixels_paper_1M/roca_no_tuning", "ROCA (no-tuning)"),
    ("navigation5x5_ablation_pixels_paper_1M/roca_no_action_edge", "ROCA (no-action-edge)"),
    ("navigation5x5_ablation_pixels_paper_1M/roca_no_action_node", "ROCA (no-action-node)"),
    ("navigation5x5_ablation_pixels_paper_1M/sac_cnn", "SAC-CNN"),
    ("navigation5x5_ablation_pixels_paper_1M/sac_slate", "SAC-SLATE"),
    ("navigation5x5_ablation_pixels_paper_1M/sac_wm_slate", "SAC-WM-SLATE"),
)
METRICS = ("eval_return", "eval_success", "eval_success_sampled", "eval_return_sampled")
SEEDS = 3
OUT = "navigation5x5_ablation_pixels_paper_1M"
TITLE = "Navigation5x5 from pixels, 3 seeds, paper preset"


def why_missing(run_dir: str) -> str | None:
    """``None`` when ``run_dir`` is a run with :data:`SEEDS` seeds at its last evaluation,
    else what is wrong with it."""
    try:
        _, rows = compare_runs.load_run(run_dir)
    except ValueError as err:
        return str(err)
    last = max(r["env_steps"] for r in rows)
    seeds = sorted({int(r.get("seed", 0)) for r in rows if r["env_steps"] == last})
    if len(seeds) < SEEDS:
        return f"{run_dir} holds {len(seeds)} seed(s) {seeds} at its last evaluation, not {SEEDS}"
    return None


def main(argv=None) -> dict[str, list[dict]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="experiments/results",
                        help="the folder that holds the arms' run folders")
    parser.add_argument("--skip-missing", action="store_true",
                        help="draw the arms that are there instead of stopping")
    args = parser.parse_args(argv)
    arms = [(os.path.join(args.results, folder), label) for folder, label in ARMS]
    missing = [(label, why) for run_dir, label in arms
               if (why := why_missing(run_dir)) is not None]
    if missing and not args.skip_missing:
        print("error: " + "; ".join(f"{label}: {why}" for label, why in missing)
              + " (--skip-missing draws the other arms)", file=sys.stderr)
        raise SystemExit(2)
    present = [(d, label) for d, label in arms if label not in dict(missing)]
    title = TITLE if not missing else f"{TITLE} ({len(present)} of {len(ARMS)} arms)"
    figures = {}
    for metric in METRICS:
        out = os.path.join(args.results, OUT, f"comparison_{metric}")
        argv = [d for d, _ in present] + ["--metric", metric, "--title", title, "--out", out]
        argv += [a for d, label in present for a in ("--label", f"{d}={label}")]
        figures[metric] = compare_runs.main(argv)
    for label, why in missing:
        print(f"left out {label}: {why}")
    summary = {m: [(r["label"], round(r["final_mean"], 3)) for r in rs]
               for m, rs in figures.items()}
    print(json.dumps(summary))
    return figures


if __name__ == "__main__":
    main()
