"""experiments.algo_cost: the products each ALGO's update and training step compute."""

import json

import pytest

from experiments import algo_cost


def test_algo_cost_ranks_the_ablations_by_what_their_updates_compute(tmp_path, capsys):
    out = tmp_path / "cost.json"
    result = algo_cost.main(["--preset", "quick", "--algos", "roca", "roca_no_tuning",
                             "roca_no_action_edge", "sac_slate", "--out", str(out)])
    rows = result["algos"]
    assert json.loads(out.read_text())["algos"].keys() == rows.keys()
    roca = rows["roca"]
    assert roca["obs"] == "slots" and roca["train_step_vs_roca"] == 1.0
    # The training step holds the update and adds acting, the environments and encoding.
    assert roca["train_step_gflop"] > roca["update_gflop"] > 0
    # Only the target entropy differs: the same programs' products.
    assert rows["roca_no_tuning"]["update_gflop"] == roca["update_gflop"]
    assert rows["roca_no_tuning"]["train_step_gflop"] == roca["train_step_gflop"]
    # Edge functions that do not take the action compute less (0.69 of ROCA's update at the
    # paper's sizes), and the mean-slot MLPs a small fraction of the GNNs'.
    assert rows["roca_no_action_edge"]["update_gflop"] < 0.9 * roca["update_gflop"]
    assert rows["sac_slate"]["update_gflop"] < 0.05 * roca["update_gflop"]
    assert "of ROCA's" in capsys.readouterr().out


def test_algo_cost_refuses_an_algo_without_a_replay_update(capsys):
    with pytest.raises(SystemExit):
        algo_cost.main(["--preset", "quick", "--algos", "ocrl"])
    assert "'ocrl' is not an ALGO with a replay update" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        algo_cost.main(["--preset", "quick", "--algos", "rocca"])
    assert "'rocca'" in capsys.readouterr().err
