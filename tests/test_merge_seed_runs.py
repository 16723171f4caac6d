"""experiments.merge_seed_runs: one-seed runs as one run folder of several seeds."""

import json
import os

import pytest

from experiments.compare_runs import main as compare
from experiments.merge_seed_runs import main as merge

CONFIG = {"algo": "roca", "task": "Navigation5x5", "obs_mode": "slots", "gamma": 0.99}


def write_seed_run(path, seed, returns, config=None, device="NVIDIA H100 80GB HBM3",
                   top=None):
    """A one-seed run folder as ``roca_jax.train --seeds 1 --seed SEED`` leaves it, one
    evaluation per 1000 steps."""
    os.makedirs(path)
    with open(path / "config.json", "w") as f:
        json.dump({"config": config or CONFIG, "seeds": 1, "first_seed": seed, "sweep": {},
                   "slate_run_dir": "/somewhere/pretrained/slate/Navigation5x5",
                   "device": device, "host_cpu": "Intel Xeon", "deterministic_gpu": True,
                   **(top or {})}, f)
    with open(path / "metrics.jsonl", "w") as f:
        for i, value in enumerate(returns):
            f.write(json.dumps({"env_steps": 1000.0 * (i + 1), "eval_return": value,
                                "eval_success": 0.5, "chunk": i + 1, "seed": seed}) + "\n")


def test_one_seed_runs_merge_into_a_run_of_several_seeds(tmp_path, capsys):
    ppo = {"ppo_config": {"clip": 0.2}}
    write_seed_run(tmp_path / "s0", 0, [-4.0, 0.0, 2.0], top=ppo)
    # seed 1 ran on another host: the machine a run used is recorded, not compared
    write_seed_run(tmp_path / "s1", 1, [-2.0, 2.0, 6.0, 8.0], device="NVIDIA H200",
                   top={**ppo, "host_cpu": "AMD EPYC"})
    write_seed_run(tmp_path / "s2", 2, [-3.0, 1.0, 4.0], top=ppo)
    out = tmp_path / "merged"
    config = merge([str(tmp_path / f"s{s}") for s in range(3)] + ["--out", str(out),
                                                                  "--baseline", "-1.85"])
    assert config["seeds"] == 3 and config["seed_list"] == [0, 1, 2]
    assert config["ppo_config"] == {"clip": 0.2} and config["config"] == CONFIG
    assert config["devices"] == ["NVIDIA H100 80GB HBM3", "NVIDIA H200", "NVIDIA H100 80GB HBM3"]
    assert config["host_cpus"] == ["Intel Xeon", "AMD EPYC", "Intel Xeon"]
    assert "host_cpu" not in config
    # relative to the merged folder, so the record holds wherever the results are checked out
    assert config["merged_from"] == ["../s0", "../s1", "../s2"]
    assert json.load(open(out / "config.json"))["merged_from"] == ["../s0", "../s1", "../s2"]
    assert sorted(os.listdir(out)) == ["config.json", "eval_curve.png", "metrics.jsonl"]
    rows = [json.loads(line) for line in open(out / "metrics.jsonl")]
    assert len(rows) == 9  # seed 1's fourth evaluation is past what the others reached
    assert "merged 3 runs, seeds [0, 1, 2], 9 rows up to 3,000" in capsys.readouterr().out
    (result,) = compare([str(out), "--out", str(tmp_path / "cmp")])
    assert result["seeds"] == 3 and result["mean"] == [-3.0, 1.0, 4.0]
    assert result["final_std"] == pytest.approx((8.0 / 3.0) ** 0.5)  # final returns 2, 6, 4


@pytest.mark.parametrize("second, message", [
    (dict(seed=0), "seed(s) [0] of"),
    (dict(seed=1, config={**CONFIG, "gamma": 0.9}),
     "the runs' configs differ (gamma: 0.99 in"),
    (dict(seed=1, top={"ppo_config": {"clip": 0.1}}),  # OCRL keeps its PPO settings apart
     "the runs' configs differ (ppo_config: {'clip': 0.2} in"),
])
def test_runs_that_are_not_one_experiment_are_refused(tmp_path, capsys, second, message):
    write_seed_run(tmp_path / "a", 0, [1.0], top={"ppo_config": {"clip": 0.2}})
    second.setdefault("top", {"ppo_config": {"clip": 0.2}})
    write_seed_run(tmp_path / "b", returns=[2.0], **second)
    with pytest.raises(SystemExit):
        merge([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "m")])
    assert message in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "m")


def test_a_field_added_after_a_run_counts_as_its_default(tmp_path, capsys):
    # Seed 0 ran before TrainConfig had continue_model (default False) and beta_continue
    # (default 1.0); the later seeds' config.json files hold both.
    newer = {**CONFIG, "continue_model": False, "beta_continue": 1.0}
    write_seed_run(tmp_path / "s0", 0, [1.0, 2.0])
    write_seed_run(tmp_path / "s1", 1, [3.0, 4.0], config=newer)
    write_seed_run(tmp_path / "s2", 2, [5.0, 6.0], config=newer)
    out = tmp_path / "merged"
    config = merge([str(tmp_path / f"s{s}") for s in range(3)] + ["--out", str(out)])
    assert config["config"] == newer
    assert config["defaults_filled_in"] == {"../s0": ["beta_continue", "continue_model"]}
    # A value that is not the default is still a different experiment.
    write_seed_run(tmp_path / "s3", 3, [1.0], config={**CONFIG, "continue_model": True})
    with pytest.raises(SystemExit):
        merge([str(tmp_path / "s0"), str(tmp_path / "s3"), "--out", str(tmp_path / "m")])
    assert "continue_model: False in" in capsys.readouterr().err


def test_one_run_or_writing_over_a_run_is_refused(tmp_path, capsys):
    write_seed_run(tmp_path / "a", 0, [1.0])
    write_seed_run(tmp_path / "b", 1, [1.0])
    with pytest.raises(SystemExit):
        merge([str(tmp_path / "a"), "--out", str(tmp_path / "m")])
    assert "merging needs at least two run folders, got 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        merge([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "a")])
    assert "is one of the runs to merge" in capsys.readouterr().err


def test_a_run_of_two_vmapped_seeds_merges_with_a_one_seed_run(tmp_path, capsys):
    # A run of --seeds 2 --seed 1 writes one row per member and evaluation, as train does.
    write_seed_run(tmp_path / "s0", 0, [-4.0, 0.0])
    pair = tmp_path / "s12"
    write_seed_run(pair, 1, [])
    saved = json.load(open(pair / "config.json"))
    (pair / "config.json").write_text(json.dumps({**saved, "seeds": 2}))
    with open(pair / "metrics.jsonl", "w") as f:
        for i, values in enumerate([(-2.0, -3.0), (2.0, 4.0)]):
            for seed, value in zip((1, 2), values, strict=True):
                f.write(json.dumps({"env_steps": 1000.0 * (i + 1), "eval_return": value,
                                    "eval_success": 0.5, "chunk": i + 1, "seed": seed}) + "\n")
    out = tmp_path / "merged"
    config = merge([str(tmp_path / "s0"), str(pair), "--out", str(out)])
    assert config["seeds"] == 3 and config["seed_list"] == [0, 1, 2]
    assert config["merged_from"] == ["../s0", "../s12"]
    (result,) = compare([str(out), "--out", str(tmp_path / "cmp")])
    assert result["seeds"] == 3 and result["mean"] == [-3.0, 2.0]
