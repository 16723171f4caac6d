"""experiments.same_numbers: two runs' logged numbers compared exactly."""

import json

import pytest

from experiments import same_numbers


def write(folder, rows):
    folder.mkdir()
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return str(folder)


ROWS = [{"chunk": 1, "seed": 0, "critic_loss": 0.5, "eval_return": -9.69},
        {"chunk": 1, "seed": 1, "critic_loss": 0.25, "eval_return": -9.77},
        {"chunk": 2, "seed": 0, "critic_loss": 0.125, "eval_return": -9.83},
        {"chunk": 2, "seed": 1, "critic_loss": 0.0625, "eval_return": float("nan")}]


def test_the_same_numbers_pass_and_a_changed_one_is_named(tmp_path, capsys):
    a = write(tmp_path / "a", ROWS)
    b = write(tmp_path / "b", ROWS)
    out = tmp_path / "same.json"
    assert same_numbers.main([a, b, "--out", str(out)]) == 0
    assert "the same numbers: 4 rows, 16 fields" in capsys.readouterr().out  # NaN == NaN
    assert json.loads(out.read_text())["verdict"] == "same"
    changed = [dict(r) for r in ROWS]
    changed[2]["critic_loss"] = 0.12500001
    c = write(tmp_path / "c", changed)
    assert same_numbers.main([a, c]) == 1
    text = capsys.readouterr().out
    assert "different: 1 of 16 fields in 4 rows" in text
    assert "evaluation 2, seed 0, critic_loss: 0.125 against 0.12500001" in text
    # Only the first evaluation: the same; an ignored field does not count.
    assert same_numbers.main([a, c, "--chunks", "1"]) == 0
    assert same_numbers.main([a, c, "--ignore", "critic_loss"]) == 0


def test_a_field_only_newer_code_logs_differs_unless_shared_fields(tmp_path, capsys):
    a = write(tmp_path / "a", ROWS)
    newer = write(tmp_path / "newer", [{**r, "eval_reward_error": 0.5} for r in ROWS])
    assert same_numbers.main([a, newer]) == 1
    assert "different: 4 of 20 fields in 4 rows" in capsys.readouterr().out
    assert same_numbers.main([a, newer, "--shared-fields"]) == 0
    assert ("the same numbers: 4 rows, 16 fields (logged by one run only: eval_reward_error)"
            in capsys.readouterr().out)
    # A shared field that differs is still caught.
    changed = [{**r, "eval_reward_error": 0.5} for r in ROWS]
    changed[0]["eval_return"] = -9.7
    assert same_numbers.main([a, write(tmp_path / "c", changed), "--shared-fields"]) == 1


def test_a_shorter_run_is_compared_on_what_both_have_and_nothing_shared_is_said(tmp_path,
                                                                               capsys):
    a = write(tmp_path / "a", ROWS)
    short = write(tmp_path / "short", ROWS[:2])
    result = same_numbers.compare(same_numbers.read_rows(a), same_numbers.read_rows(short))
    assert (result["rows"], result["only_in_a"], result["only_in_b"]) == (2, 2, 0)
    other = write(tmp_path / "other", [{"chunk": 5, "seed": 0, "critic_loss": 1.0}])
    assert same_numbers.main([a, other]) == 2
    assert "no evaluation is in both" in capsys.readouterr().out
    # A sweep writes one row per grid point for each evaluation and seed, in order.
    sweep = [{"chunk": 1, "seed": 0, "target_entropy_coef": c, "alpha": c / 10}
             for c in (0.3, 0.9)]
    rows = same_numbers.read_rows(write(tmp_path / "sweep", sweep))
    assert [rows[(1, 0, n)]["target_entropy_coef"] for n in (0, 1)] == [0.3, 0.9]


def test_missing_or_damaged_metrics_are_named(tmp_path, capsys):
    a = write(tmp_path / "a", ROWS)
    with pytest.raises(SystemExit):
        same_numbers.main([a, str(tmp_path / "nowhere")])
    assert "has no metrics.jsonl" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.jsonl").write_text('{"chunk": 1}\n{oops\n')
    with pytest.raises(SystemExit):
        same_numbers.main([a, str(bad)])
    assert "line 2 is not JSON" in capsys.readouterr().err


def test_runs_of_different_configs_get_no_determinism_verdict(tmp_path, capsys):
    a = write(tmp_path / "a", ROWS)
    b = write(tmp_path / "b", ROWS)
    for folder, coef in ((a, 0.6), (b, 0.3)):
        with open(f"{folder}/config.json", "w") as f:
            json.dump({"config": {"task": "Navigation5x5", "target_entropy_coef": coef},
                       "seeds": 1, "first_seed": 0}, f)
    out = tmp_path / "verdict.json"
    assert same_numbers.main([a, b, "--out", str(out)]) == 3
    assert "configs differ" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    assert saved["verdict"] == "configs differ"
    assert saved["config_differences"] == {"target_entropy_coef": [0.6, 0.3]}
    with open(f"{b}/config.json", "w") as f:
        json.dump({"config": {"task": "Navigation5x5", "target_entropy_coef": 0.6},
                   "seeds": 1, "first_seed": 0}, f)
    assert same_numbers.main([a, b]) == 0
