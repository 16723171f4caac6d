"""experiments.slot_attention_autoencoder: our slot encoder with a pixel-mixture decoder."""

import json

import pytest

from experiments.slot_attention_autoencoder import main

TINY = ["--task", "navigation5x5", "--preset", "quick", "--batch", "4", "--lr", "1e-3",
        "--warmup", "1", "--set", "num_frames=64", "--set", "val_frames=16",
        "--set", "resolution=16", "--set", "collect_envs=16", "--set", "eval_batch=8"]


def test_the_autoencoder_learns_and_writes_its_curve(tmp_path):
    out = tmp_path / "curve.json"
    result = main([*TINY, "--steps", "12", "--eval-every", "4", "--data-root",
                   str(tmp_path / "data"), "--out", str(out)])
    assert [row["step"] for row in result["curve"]] == [4, 8, 12]
    first, last = result["curve"][0], result["curve"][-1]
    assert last["val_mse"] < first["val_mse"]  # reconstruction improves on held-out frames
    for row in result["curve"]:
        assert -1.0 <= row["fg_ari_attention"] <= 1.0 and -1.0 <= row["fg_ari_alpha"] <= 1.0
    assert result["resolution"] == 16 and result["num_slots"] == 6
    assert result["encoder_variant"] == "ocrl"
    assert json.loads(out.read_text())["curve"] == result["curve"]


def test_a_bad_override_names_the_field(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([*TINY, "--set", "resolution=18", "--data-root", str(tmp_path)])
    assert "resolution=18 must be a multiple of 4" in capsys.readouterr().err
