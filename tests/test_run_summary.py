"""experiments.run_summary: a run's per-seed record numbers from its metrics and log."""

import json

import pytest

from experiments import run_summary


def write_run(folder, rows):
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(
        {"config": {"task": "ObjectReaching", "algo": "roca"}, "seeds": 2, "first_seed": 0}))
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(folder)


SUCCESS = {0: [0.1, 0.5, 0.95, 0.1, 0.9], 1: [0.2, 0.3, 0.4, 0.6, 0.8]}
Q = [0.2, 0.4, 0.9, 0.85, 0.9]


def rows():
    out = []
    for i in range(5):  # evaluations at 100, 200, ..., 500 steps, the seeds interleaved
        for seed, values in SUCCESS.items():
            out.append({"chunk": i + 1, "seed": seed, "env_steps": 100.0 * (i + 1),
                        "eval_success": values[i], "eval_q_start": Q[i],
                        "train_return": values[i] / 2, "critic_loss": 1.0,
                        **({"train_success": 0.5 + i / 10} if seed == 0 else {})})
    return out


def test_per_seed_numbers(tmp_path):
    run = write_run(tmp_path / "run", rows())
    got = run_summary.summary(run, last=2, from_step=300, reach=0.9, below=0.2)
    assert (got["task"], got["algo"]) == ("ObjectReaching", "roca")
    s0, s1 = got["per_seed"]["0"], got["per_seed"]["1"]
    assert (s0["evaluations"], s0["final_step"], s0["final_eval_success"]) == (5, 500, 0.9)
    assert s0["mean_of_last_2_evaluations"] == {"eval_q_start": 0.875, "eval_success": 0.5,
                                                 "train_return": 0.25,
                                                 "train_success": 0.85}  # no critic_loss
    assert s0["mean_from_300"]["eval_success"] == pytest.approx((0.95 + 0.1 + 0.9) / 3, abs=1e-4)
    assert s0["first_step_with_eval_success_at_least_0.9"] == 300
    assert s0["evaluations_with_eval_success_at_least_0.9"] == 2
    assert s0["steps_from_300_with_eval_success_below_0.2"] == [400]  # 100 is before 300
    assert s0["eval_q_start_at_those_steps"] == [0.85]
    assert s0["train_success_at_those_steps"] == [0.8]  # the fourth interval's
    assert s1["first_step_with_eval_success_at_least_0.9"] is None
    assert s1["steps_from_300_with_eval_success_below_0.2"] == []
    assert "eval_q_start_at_those_steps" not in s1


def test_from_step_table_sets_the_good_evaluations_beside_the_falls(tmp_path):
    """Six evaluations of one seed from step 300 (and one before, left out): success 0.95,
    0.1, 0.92, 0.4, 0.0, 1.0. The good ones (0.95, 0.92, 1.0) and the falls (0.1, 0.0) are
    described apart; the step-0 row and keys a row lacks change nothing."""
    success = [0.0, 0.95, 0.1, 0.92, 0.4, 0.0, 1.0]
    q = [0.1, 0.9, 0.88, 0.91, 0.9, 0.86, 0.92]
    disc = [0.0, 0.85, 0.08, 0.86, 0.35, 0.0, 0.9]
    ratio = [9.0, 1.0, 0.7, 1.2, 0.8, 0.5, 1.1]  # eval_transition_error / transition_loss
    rows = []
    for i, v in enumerate(success):
        row = {"chunk": i, "seed": 0, "env_steps": 100.0 * i + (0 if i else -500),
               "eval_success": v, "eval_q_start": q[i], "eval_discounted_return": disc[i],
               "eval_transition_error": 2.0 * ratio[i], "transition_loss": 2.0,
               "eval_steps": 100.0 if v < 0.9 else 20.0 + i}
        if i != 3:
            row["eval_reward_error"] = 0.01 * i
        rows.append(row)
    run = write_run(tmp_path / "run", rows)
    got = run_summary.summary(run, from_step=100, reach=0.9, below=0.2, weak=0.5)
    table = got["per_seed"]["0"]["from_100"]
    assert {k: table[k] for k in ("evaluations", "at_least_0.9", "below_0.2", "below_0.5")} == {
        "evaluations": 6, "at_least_0.9": 3, "below_0.2": 2, "below_0.5": 3}
    good, falls = table["those_at_least_0.9"], table["those_below_0.2"]
    assert good["evaluations"] == 3 and falls["evaluations"] == 2
    assert good["transition_error_over_replayed_loss"] == pytest.approx(1.1)
    assert falls["transition_error_over_replayed_loss"] == pytest.approx(0.6)
    assert good["eval_reward_error"] == pytest.approx(0.035)  # steps 100 and 600; 300 lacks it
    assert good["eval_steps"] == pytest.approx(23.0) and falls["eval_steps"] == 100.0
    assert good["eval_q_start_range"] == [0.9, 0.92]
    assert falls["eval_discounted_return_range"] == [0.0, 0.08]
    assert falls["q_start_minus_discounted_return"] == pytest.approx((0.80 + 0.86) / 2)
    assert good["q_start_minus_discounted_return"] == pytest.approx(0.05)
    assert table["all"]["evaluations"] == 6
    assert "eval_timeout" not in good and "eval_transition_copy_error" not in good
    with pytest.raises(ValueError, match="--below <= --weak <= --reach, got 0.2, 0.95 and 0.9"):
        run_summary.summary(run, from_step=100, weak=0.95)


LOG = """SLATE encoder: x
ObjectReaching: 1 seed(s), 1,005,008 env steps each (total_steps=...); run folder r
[....................]    15,008 steps         89 steps/s
    eval return +0.2
[....................]    25,008 steps      1,547 steps/s
[....................]    35,008 steps      1,551 steps/s
resuming r with its saved config (1 seeds)
ObjectReaching: 1 seed(s), 1,005,008 env steps each (total_steps=...); run folder r
[#...................]    45,008 steps        221 steps/s
[#...................]    55,008 steps      1,560 steps/s
"""


def test_rate_leaves_out_each_calls_first_line(tmp_path):
    assert run_summary.log_rate(LOG) == {"env_steps_per_s_median": 1551, "min": 1547,
                                         "max": 1560, "lines": 3}
    with pytest.raises(ValueError, match="no progress line"):
        run_summary.log_rate(LOG.splitlines()[2])


def test_bad_input_is_named(tmp_path, capsys):
    run = write_run(tmp_path / "run", rows())
    with pytest.raises(SystemExit, match="metric 'eval_return' is missing"):
        run_summary.main([run, "--metric", "eval_return"])
    with pytest.raises(SystemExit, match="--last must be at least 1"):
        run_summary.main([run, "--last", "0"])
    with pytest.raises(SystemExit, match="is not a training run folder"):
        run_summary.main([str(tmp_path / "nowhere")])
    out = tmp_path / "summary.json"
    run_summary.main([run, "--out", str(out)])
    assert json.loads(out.read_text())["per_seed"]["1"]["final_eval_success"] == 0.8
