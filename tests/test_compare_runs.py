"""experiments.compare_runs: curves and ranked table from training run folders."""

import json
import os

import pytest

from experiments.compare_runs import main


def write_run(path, algo, returns_by_seed, sweep=None, extra=None):
    """A run folder as roca_jax.train leaves it: ``returns_by_seed[seed]`` per evaluation at
    1000, 2000, ... steps."""
    os.makedirs(path)
    with open(path / "config.json", "w") as f:
        json.dump({"config": {"algo": algo, "task": "Navigation5x5", "obs_mode": "slots"},
                   "seeds": len(returns_by_seed), "sweep": sweep or {}}, f)
    with open(path / "metrics.jsonl", "w") as f:
        for seed, returns in enumerate(returns_by_seed):
            for i, value in enumerate(returns):
                row = {"env_steps": 1000.0 * (i + 1), "eval_return": value, "seed": seed,
                       **(extra or {})}
                f.write(json.dumps(row) + "\n")


def test_curves_are_ranked_by_their_final_mean(tmp_path):
    write_run(tmp_path / "roca", "roca", [[-5.0, 1.0, 3.0], [-3.0, 2.0, 4.0]])
    write_run(tmp_path / "sac", "sac_slate", [[-6.0, -4.0, -2.0], [-6.0, -2.0, 0.0]])
    out = tmp_path / "cmp"
    results = main([str(tmp_path / "sac"), str(tmp_path / "roca"), "--out", str(out),
                    "--label", f"{tmp_path / 'roca'}=ROCA"])
    by_label = {r["label"]: r for r in results}
    assert by_label["ROCA"]["final_mean"] == 3.5 and by_label["ROCA"]["final_std"] == 0.5
    assert by_label["ROCA"]["mean"] == [-4.0, 1.5, 3.5] and by_label["ROCA"]["seeds"] == 2
    sac = by_label["sac_slate"]
    assert sac["final_mean"] == -1.0 and sac["best_mean"] == -1.0
    assert sorted(os.listdir(out)) == ["comparison.json", "comparison.md", "comparison.png"]
    text = (out / "comparison.md").read_text().splitlines()
    assert text[4].startswith("| 1 | ROCA | Navigation5x5 | slots | 2 | 3,000 | 3.500 +- 0.500")
    assert text[5].startswith("| 2 | sac_slate |")


def test_one_seed_and_a_step_limit_select_rows(tmp_path, capsys):
    write_run(tmp_path / "three", "roca", [[-5.0, 1.0, 3.0], [-3.0, 2.0, 4.0], [0.0, 0.0, 9.0]])
    write_run(tmp_path / "probe", "roca", [[-1.0, 5.0]])
    results = main([str(tmp_path / "three"), str(tmp_path / "probe"), "--out",
                    str(tmp_path / "cmp"), "--seed", "0", "--max-steps", "2000",
                    "--label", f"{tmp_path / 'probe'}=probe"])
    by_label = {r["label"]: r for r in results}
    assert by_label["roca"]["mean"] == [-5.0, 1.0] and by_label["roca"]["seeds"] == 1
    assert by_label["probe"]["final_mean"] == 5.0 and by_label["probe"]["final_step"] == 2000
    with pytest.raises(SystemExit) as err:
        main([str(tmp_path / "probe"), "--out", str(tmp_path / "cmp"), "--seed", "2"])
    assert err.value.code == 2
    assert "has no seed 2; it has seeds [0]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path / "probe"), "--out", str(tmp_path / "cmp"), "--max-steps", "500"])
    assert "no evaluation at or before --max-steps=500; its first is at 1000" in (
        capsys.readouterr().err)


def test_a_sweep_gives_one_curve_per_grid_point(tmp_path):
    path = tmp_path / "sweep"
    os.makedirs(path)
    with open(path / "config.json", "w") as f:
        json.dump({"config": {"algo": "roca", "task": "Navigation5x5", "obs_mode": "state"},
                   "seeds": 1, "sweep": {"target_entropy_coef": [0.3, 0.6]}}, f)
    with open(path / "metrics.jsonl", "w") as f:
        for coef, value in ((0.3, 3.0), (0.6, -2.0)):
            f.write(json.dumps({"env_steps": 1000.0, "eval_return": value, "seed": 0,
                                "target_entropy_coef": coef}) + "\n")
    results = main([str(path), "--out", str(tmp_path / "cmp")])
    assert [(r["label"], r["final_mean"]) for r in results] == [
        ("roca target_entropy_coef=0.3", 3.0), ("roca target_entropy_coef=0.6", -2.0)]


def test_a_folder_that_is_no_run_is_named(tmp_path, capsys):
    os.makedirs(tmp_path / "empty")
    with pytest.raises(SystemExit) as err:
        main([str(tmp_path / "empty"), "--out", str(tmp_path / "cmp")])
    assert err.value.code == 2
    assert "is not a training run folder" in capsys.readouterr().err
    write_run(tmp_path / "r", "roca", [[1.0]])
    with pytest.raises(SystemExit):
        main([str(tmp_path / "r"), "--out", str(tmp_path / "cmp"), "--metric", "eval_success"])
    assert "does not log 'eval_success'" in capsys.readouterr().err


def test_a_printed_training_log_is_transcribed_into_numbers_and_a_curve(tmp_path):
    """experiments.transcribe_train_log reads the progress and evaluation lines that
    roca_jax.train prints (a warning between them is skipped) and nothing else."""
    from experiments.transcribe_train_log import main as transcribe

    (tmp_path / "log.txt").write_text(
        "Navigation5x5: 3 seed(s), 405,008 env steps each\n"
        "[....................]    15,008 steps        412 steps/s\n"
        "    eval return -10.113 +- 0.459  success 0.000 +- 0.000  sampled -1.718  train "
        "return -1.701  alpha 0.0046\n"
        "WARNING:absl:Waiting for previous save to complete took 1.6 seconds.\n"
        "[#####...............]   115,008 steps        817 steps/s\n"
        "    eval return -3.566 +- 1.516  success 0.300 +- 0.072  sampled +0.110  train "
        "return +2.409  alpha 0.0140\n")
    rows = transcribe([str(tmp_path), "--baseline", "-1.85"])
    assert [r["env_steps"] for r in rows] == [15008, 115008]
    assert rows[1] == {"env_steps": 115008, "steps_per_s": 817, "eval_return_mean": -3.566,
                       "eval_return_std": 1.516, "eval_success_mean": 0.3,
                       "eval_success_std": 0.072, "eval_return_sampled_mean": 0.11,
                       "train_return_mean": 2.409, "alpha_mean": 0.014}
    assert json.loads((tmp_path / "curve.json").read_text()) == rows
    assert (tmp_path / "eval_curve.png").stat().st_size > 1000
    (tmp_path / "log.txt").write_text("nothing printed\n")
    with pytest.raises(SystemExit):
        transcribe([str(tmp_path)])
