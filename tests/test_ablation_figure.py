"""experiments.ablation_figure: the eight arms of issue 7's figure, or a clear refusal."""

import json
import os

import pytest

from experiments import ablation_figure


def write_run(path, seeds, final):
    """A run folder of ``seeds`` seeds, two evaluations; seed s ends at ``final + s``."""
    os.makedirs(path)
    config = {"algo": "x", "task": "Navigation5x5", "obs_mode": "slots"}
    with open(path / "config.json", "w") as f:
        json.dump({"config": config, "seeds": len(seeds), "sweep": {}}, f)
    with open(path / "metrics.jsonl", "w") as f:
        for step, base in ((1000.0, 0.0), (2000.0, final)):
            for s in seeds:
                value = base + s if step == 2000.0 else base
                f.write(json.dumps({"env_steps": step, "seed": s, **{
                    m: value for m in ablation_figure.METRICS}}) + "\n")


def test_the_figure_has_every_arm_in_order_or_names_the_missing_one(tmp_path, capsys):
    for i, (folder, _) in enumerate(ablation_figure.ARMS):
        # the no-action-node arm has one seed, as after session 52
        seeds = [0] if "no_action_node" in folder else [0, 1, 2]
        write_run(tmp_path / folder, seeds, float(i))
    with pytest.raises(SystemExit):
        ablation_figure.main(["--results", str(tmp_path)])
    err = capsys.readouterr().err
    assert "ROCA (no-action-node):" in err and "holds 1 seed(s) [0]" in err
    assert "SAC-CNN" not in err  # only the arm that is short is named

    figures = ablation_figure.main(["--results", str(tmp_path), "--skip-missing"])
    assert set(figures) == set(ablation_figure.METRICS)
    labels = [r["label"] for r in figures["eval_return"]]
    assert labels == [label for _, label in ablation_figure.ARMS
                      if label != "ROCA (no-action-node)"]
    # arm i ends at i + mean(0, 1, 2) = i + 1
    assert [r["final_mean"] for r in figures["eval_return"]] == [1.0, 2.0, 3.0, 4.0, 6.0,
                                                                  7.0, 8.0]
    out = tmp_path / ablation_figure.OUT / "comparison_eval_success_sampled"
    assert sorted(os.listdir(out)) == ["comparison.json", "comparison.md", "comparison.png"]
    assert (out / "comparison.md").read_text().startswith(
        "Navigation5x5 from pixels, 3 seeds, paper preset (7 of 8 arms)\n")

    node = tmp_path / ablation_figure.ARMS[4][0]
    for name in ("config.json", "metrics.jsonl"):
        os.remove(node / name)
    write_run(tmp_path / "again", [0, 1, 2], 4.0)
    os.rmdir(node)
    os.rename(tmp_path / "again", node)
    figures = ablation_figure.main(["--results", str(tmp_path)])
    assert len(figures["eval_return"]) == 8 and figures["eval_return"][4]["seeds"] == 3
    assert (out / "comparison.md").read_text().startswith(
        "Navigation5x5 from pixels, 3 seeds, paper preset\n")
