"""Per-seed summary of a finished training run: the numbers a result's ``record.json`` quotes.

    python -m experiments.run_summary RUN_DIR [--metric eval_success] [--last 20]
        [--from-step 500000] [--reach 0.9] [--below 0.2] [--weak 0.5] [--log LOG]
        [--out FILE]

For each seed of ``RUN_DIR`` (``config.json`` and ``metrics.jsonl`` of ``python -m
roca_jax.train``) it gives the final value of ``--metric``, the mean of the last ``--last``
evaluations (of every logged ``eval_*`` metric, ``train_return`` and ``train_success``), the
mean from ``--from-step`` on, the first step where the metric reaches ``--reach`` and how many
evaluations do, and the steps from ``--from-step`` on where it falls below ``--below`` (a
policy that learned and then lost it), with the critic's start value ``eval_q_start`` at
those steps where the run logs it, and the training episodes' success over the interval
that ended at each (``train_success``: a fall that the interval's own episodes do not show
lasted less than the interval). ``--log`` reads the training log's progress lines
(``... steps   1,561 steps/s``) and adds the median rate, leaving out each call's first line,
which includes compilation. Before this, session records were summed up by hand.

From ``--from-step`` on it also counts the evaluations (all, at least ``--reach``, below
``--below`` and below ``--weak``) and, where the run logs them, describes the good ones (at
least ``--reach``) beside the falls (below ``--below``), as the Object Reaching records do
(``from_<step>``): the medians of the on-policy transition error over the replayed
``transition_loss``, of ``eval_reward_error``, ``eval_transition_copy_error``,
``eval_steps`` and ``eval_timeout``, the range of the critic's start value and of the
greedy episodes' discounted return, and the median of their difference (in the run's own
gamma): a start value far above the return is a critic that overestimates.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from experiments.compare_runs import load_run
from experiments.transcribe_train_log import PROGRESS


def _means(rows: list[dict]) -> dict[str, float]:
    keys = sorted({k for r in rows for k in r
                   if k.startswith("eval_") or k in ("train_return", "train_success")})
    return {k: round(float(np.mean([r[k] for r in rows if k in r])), 4) for k in keys}


def _median(rows: list[dict], value) -> float | None:
    """Median of ``value(row)`` over the rows that log what it reads; None without any."""
    got = []
    for r in rows:
        try:
            got.append(float(value(r)))
        except (KeyError, ZeroDivisionError):
            continue
    return round(float(np.median(got)), 4) if got else None


def _range(rows: list[dict], key: str) -> list[float] | None:
    got = [float(r[key]) for r in rows if key in r]
    return [round(min(got), 3), round(max(got), 3)] if got else None


def describe(rows: list[dict]) -> dict:
    """The falls' signature over ``rows`` (see the module docstring); keys the run does not
    log are left out."""
    out = {"evaluations": len(rows),
           "transition_error_over_replayed_loss": _median(
               rows, lambda r: r["eval_transition_error"] / r["transition_loss"]),
           "eval_reward_error": _median(rows, lambda r: r["eval_reward_error"]),
           "eval_transition_copy_error": _median(rows, lambda r: r["eval_transition_copy_error"]),
           "eval_steps": _median(rows, lambda r: r["eval_steps"]),
           "eval_timeout": _median(rows, lambda r: r["eval_timeout"]),
           "eval_q_start_range": _range(rows, "eval_q_start"),
           "eval_discounted_return_range": _range(rows, "eval_discounted_return"),
           "q_start_minus_discounted_return": _median(
               rows, lambda r: r["eval_q_start"] - r["eval_discounted_return"])}
    return {k: v for k, v in out.items() if v is not None}


def late_table(late: list[dict], falls: list[dict], metric: str, reach: float, below: float,
               weak: float) -> dict:
    """Counts of ``late``'s evaluations by ``metric`` and the signature of the good ones and
    of ``falls`` (those below ``below``), and of all of them."""
    value = [float(r[metric]) for r in late]
    good = [r for r, v in zip(late, value, strict=True) if v >= reach]
    return {"evaluations": len(late),
            f"at_least_{reach:g}": len(good), f"below_{below:g}": len(falls),
            f"below_{weak:g}": sum(v < weak for v in value),
            "all": describe(late), f"those_at_least_{reach:g}": describe(good),
            f"those_below_{below:g}": describe(falls)}


def seed_summary(rows: list[dict], metric: str, last: int, from_step: float, reach: float,
                 below: float, weak: float = 0.5) -> dict:
    """Summary of one seed's rows (any order); ``ValueError`` if a row lacks ``metric``."""
    rows = sorted(rows, key=lambda r: r["env_steps"])
    missing = [int(r["env_steps"]) for r in rows if metric not in r]
    if missing:
        raise ValueError(f"metric {metric!r} is missing at steps {missing[:5]}; the rows log "
                         f"{sorted(k for k in rows[0] if k.startswith('eval_'))}")
    values = [float(r[metric]) for r in rows]
    late = [r for r in rows if r["env_steps"] >= from_step]
    reached = [int(r["env_steps"]) for r, v in zip(rows, values, strict=True) if v >= reach]
    low = [r for r in late if float(r[metric]) < below]
    out = {
        "evaluations": len(rows),
        "final_step": int(rows[-1]["env_steps"]),
        f"final_{metric}": round(values[-1], 4),
        f"mean_of_last_{last}_evaluations": _means(rows[-last:]),
        f"mean_from_{int(from_step)}": _means(late) if late else {},
        f"first_step_with_{metric}_at_least_{reach:g}": reached[0] if reached else None,
        f"evaluations_with_{metric}_at_least_{reach:g}": len(reached),
        f"steps_from_{int(from_step)}_with_{metric}_below_{below:g}":
            [int(r["env_steps"]) for r in low],
    }
    out[f"from_{int(from_step)}"] = late_table(late, low, metric, reach, below, weak)
    # The critic's start value, and the success of the training episodes of the interval that
    # ended there (the sampled policy over the whole interval, where the evaluation is one
    # snapshot of the greedy policy at its end), where the run logs them.
    for key in ("eval_q_start", "train_success"):
        if low and all(key in r for r in low):
            out[f"{key}_at_those_steps"] = [round(float(r[key]), 3) for r in low]
    return out


def log_rate(text: str) -> dict:
    """Median and range of the progress lines' steps/s, leaving out each call's first line
    (a call starts at its header, the line with ``env steps each (``, or at the log's top)."""
    rates, first = [], True
    for line in text.splitlines():
        if "env steps each (" in line:
            first = True
            continue
        match = PROGRESS.search(line)
        if match is None:
            continue
        if not first:
            rates.append(int(match.group(2).replace(",", "")))
        first = False
    if not rates:
        raise ValueError("the log has no progress line ('... N steps  R steps/s') past a "
                         "call's first")
    return {"env_steps_per_s_median": int(np.median(rates)), "min": min(rates),
            "max": max(rates), "lines": len(rates)}


def summary(run_dir: str, metric: str = "eval_success", last: int = 20,
            from_step: float = 500_000, reach: float = 0.9, below: float = 0.2,
            log: str | None = None, weak: float = 0.5) -> dict:
    if last < 1:
        raise ValueError(f"--last must be at least 1, got {last}")
    if not below <= weak <= reach:
        raise ValueError(f"the thresholds must satisfy --below <= --weak <= --reach, got "
                         f"{below:g}, {weak:g} and {reach:g}")
    saved, rows = load_run(run_dir)
    seeds = sorted({int(r.get("seed", 0)) for r in rows})
    out = {"run_dir": run_dir, "task": saved["config"].get("task"),
           "algo": saved["config"].get("algo"), "metric": metric,
           "per_seed": {str(s): seed_summary([r for r in rows if int(r.get("seed", 0)) == s],
                                             metric, last, from_step, reach, below, weak)
                        for s in seeds}}
    if log is not None:
        with open(log) as f:
            out["rate"] = log_rate(f.read())
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--metric", default="eval_success")
    p.add_argument("--last", type=int, default=20)
    p.add_argument("--from-step", type=float, default=500_000)
    p.add_argument("--reach", type=float, default=0.9)
    p.add_argument("--below", type=float, default=0.2)
    p.add_argument("--weak", type=float, default=0.5,
                   help="also count the evaluations from --from-step below this")
    p.add_argument("--log", default=None, help="training log whose progress lines give the rate")
    p.add_argument("--out", default=None, help="write the summary here as JSON too")
    a = p.parse_args(argv)
    try:
        result = summary(a.run_dir, a.metric, a.last, a.from_step, a.reach, a.below, a.log,
                         a.weak)
    except (ValueError, OSError) as e:
        sys.exit(f"run_summary: {e}")
    text = json.dumps(result, indent=2)
    print(text, flush=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    return result


if __name__ == "__main__":
    main()
