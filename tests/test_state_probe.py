"""experiments.state_probe: labels, the probe's indifference to slot order, the split."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import state_probe


def test_labels_are_cells_in_play_and_one_class_out_of_it():
    # Two objects on a 5x5 grid: (row 1, col 3) in play; (row 4, col 0) left the game.
    features = np.array([[[0.25, 0.75, 1.0, 1.0, 0.0],
                          [1.00, 0.00, 0.0, 0.0, 1.0]]], np.float32)
    np.testing.assert_array_equal(state_probe.labels_of(features, 5), [[1 * 5 + 3, 25]])


def test_the_probe_reads_slots_as_a_set():
    probe = state_probe.CellProbe(n_objects=3, classes=10, hidden=16)
    z = jax.random.normal(jax.random.key(0), (2, 4, 8))
    params = probe.init(jax.random.key(1), z)
    out = probe.apply(params, z)
    assert out.shape == (2, 3, 10)
    shuffled = probe.apply(params, z[:, jnp.array([2, 0, 3, 1])])
    np.testing.assert_allclose(shuffled, out, atol=1e-5)
    assert not np.allclose(probe.apply(params, z[::-1]), out, atol=1e-3)


def test_whole_environments_are_held_out_and_scores_recorded():
    result = state_probe.main(["--preset", "quick", "--steps", "8", "--fit-steps", "10",
                               "--hidden", "16", "--batch-size", "8", "--held-out-envs", "2",
                               "--train-envs", "1", "2", "--set", "num_envs=4"])
    assert (result["train_frames"], result["held_out_frames"]) == (8 * 2, 8 * 2)
    assert result["classes"] == 26
    assert [(f["input"], f["train_envs"], f["train_frames"]) for f in result["fits"]] == [
        ("slots", 1, 8), ("slots", 2, 16), ("object_vectors", 1, 8), ("object_vectors", 2, 16)]
    for fit in result["fits"]:
        assert [r["fit_step"] for r in fit["rows"]] == list(range(1, 11))
        for r in fit["rows"]:
            for name in ("cell_accuracy", "in_play_accuracy", "frames_all_right"):
                assert 0.0 <= r[name] <= 1.0


def test_bad_arguments_name_the_value_and_what_is_allowed(capsys):
    with pytest.raises(SystemExit):
        state_probe.main(["--preset", "quick", "--steps", "2", "--held-out-envs", "4",
                          "--set", "num_envs=4"])
    assert "--held-out-envs must be in 1..3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        state_probe.main(["--preset", "quick", "--steps", "2", "--train-envs", "4",
                          "--set", "num_envs=4"])
    assert "--train-envs 4: must be in 1..2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        state_probe.main(["--fit-steps", "0"])
    assert "--fit-steps must be at least 1, got 0" in capsys.readouterr().err
