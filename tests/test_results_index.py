"""``experiments.results_index``: the index of ``experiments/results/`` is built from the files,
and the committed one lists every result."""

import json
import os

from experiments import results_index as ri


def _write(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)


def _tree(root):
    # A run with a record and two seeds at the last evaluation (success 1.0 and 0.5).
    rows = [
        {"env_steps": 500.0, "seed": 0, "eval_return": 0.1, "eval_success": 0.0},
        {"env_steps": 1000.0, "seed": 0, "eval_return": 1.0, "eval_success": 1.0},
        {"env_steps": 1000.0, "seed": 1, "eval_return": 0.5, "eval_success": 0.5},
    ]
    _write(os.path.join(root, "run_a", "metrics.jsonl"), "\n".join(map(json.dumps, rows)) + "\n")
    _write(
        os.path.join(root, "run_a", "record.json"),
        json.dumps(
            {
                "device": "NVIDIA H100 80GB HBM3 (81559 MiB)",
                "date": "2026-12-25 (session 48)",
                "issue": 6,
                "what": "ROCA from pixels (slots; frozen). Second sentence.",
            }
        ),
    )
    # A group folder holding one run known by its config and returned card alone.
    config = {
        "config": {"task": "Navigation5x5", "algo": "sac_slate", "obs_mode": "slots",
                   "total_steps": 1000, "gamma": 0.95},
        "seeds": 3,
        "first_seed": 0,
    }
    _write(os.path.join(root, "group", "run_b", "config.json"), json.dumps(config))
    _write(os.path.join(root, "group", "run_b", "card.txt"), "name\nNVIDIA H200, 143771 MiB\n")
    # A figure of compare_runs in the group: its metric, run count and title.
    _write(
        os.path.join(root, "group", "comparison_eval_success", "comparison.json"),
        json.dumps({"metric": "eval_success", "runs": [{}, {}]}),
    )
    _write(os.path.join(root, "group", "comparison_eval_success", "comparison.md"), "Horizon\n")
    # A SLATE run: the headline is the last held-out FG-ARI.
    slate = {"config": {"task": "Navigation5x5", "resolution": 64, "num_slots": 6,
                        "slot_size": 64, "steps": 20000}, "preset": "paper", "device": "cpu"}
    _write(os.path.join(root, "slate_c", "config.json"), json.dumps(slate))
    _write(
        os.path.join(root, "slate_c", "metrics.jsonl"),
        json.dumps({"kind": "val", "step": 2000, "fg_ari": 0.25}) + "\n"
        + json.dumps({"kind": "val", "step": 20000, "fg_ari": 0.6123}) + "\n"
        + json.dumps({"kind": "train", "step": 20010, "loss": 1.0}) + "\n",
    )
    _write(
        os.path.join(root, "bench_x_h200.json"),
        json.dumps(
            {"benchmark": "roca_update", "device": "NVIDIA H200", "date": "2026-12-13T10:00"}
        ),
    )
    _write(os.path.join(root, "figure.png"), "not really a png")
    _write(
        os.path.join(root, "NOTES.md"),
        "# Notes\n\n## Session 1\n\nsee `bench_x_h200.json`.\n\n## Session 2 (CPU)\n\n"
        "The runs in `group/`: `run_b/` is SAC-SLATE; and `run_a/` here.\n",
    )


def test_index_rows_come_from_the_files(tmp_path):
    root = str(tmp_path)
    _tree(root)
    assert ri.entries(root) == [
        "bench_x_h200.json",
        "figure.png",
        "group/",
        "group/comparison_eval_success/",
        "group/run_b/",
        "run_a/",
        "slate_c/",
    ]
    text = ri.build(root)
    rows = {line.split("`")[1]: line for line in text.splitlines() if line.startswith("| `")}
    assert rows["run_a/"] == (
        "| `run_a/` | H100 | 2026-12-25 | 6 | ROCA from pixels (slots; frozen) "
        "| success 0.750 at 1,000 (2 seeds) | Session 2 (CPU) |"
    )
    assert rows["group/run_b/"] == (
        "| `group/run_b/` | H200 | - | - | sac_slate, Navigation5x5, obs slots, 3 seeds from 0, "
        "1,000 steps, gamma 0.95 | - | Session 2 (CPU) |"
    )
    assert rows["slate_c/"] == (
        "| `slate_c/` | CPU | - | - | SLATE pre-training, Navigation5x5, paper preset, "
        "6 slots x 64, 64 px, 20,000 steps | FG-ARI 0.612 at 20,000 | - |"
    )
    assert rows["bench_x_h200.json"] == (
        "| `bench_x_h200.json` | H200 | 2026-12-13 | - | roca_update | - | Session 1 |"
    )
    assert rows["group/comparison_eval_success/"] == (
        "| `group/comparison_eval_success/` | - | - | - | eval_success of 2 runs (`compare_runs`): "
        "Horizon | - | - |"
    )
    assert rows["figure.png"] == "| `figure.png` | - | - | - | figure | - | - |"
    assert rows["group/"] == "| `group/` | - | - | - | - | - | Session 2 (CPU) |"


def test_check_names_what_the_index_lacks(tmp_path, capsys):
    root = str(tmp_path)
    _tree(root)
    assert ri.main(["--root", root]) == 0
    assert ri.main(["--root", root, "--check"]) == 0
    os.makedirs(os.path.join(root, "group", "run_new"))
    _write(os.path.join(root, "late.json"), "{}")
    assert ri.missing(root) == ["group/run_new/", "late.json"]
    assert ri.main(["--root", root, "--check"]) == 1
    assert "lacks 2 entries: group/run_new/, late.json" in capsys.readouterr().err


def test_one_line_keeps_parentheses_and_abbreviations():
    assert ri._one_line("A (b. c; d) end. F") == "A (b. c; d) end"
    assert ri._one_line("By J. Smith. Then") == "By J. Smith"
    assert ri._one_line("Uses e.g. X here; then more") == "Uses e.g. X here"
    assert ri._one_line("x" * 200, limit=10) == "xxxxxxx..."
    assert ri._one_line("a | b") == "a / b"


def test_short_device_names_the_cards():
    assert ri.short_device("NVIDIA H100 80GB HBM3 (81559 MiB, driver 580)") == "H100"
    assert ri.short_device("NVIDIA H100 80GB HBM3 NVIDIA H200") == "H100, H200"
    assert ri.short_device("cpu (2-core development machine)") == "CPU"
    assert ri.short_device(None) == "-"


def test_the_committed_index_lists_every_result():
    assert ri.missing() == [], "rebuild it: python -m experiments.results_index"
