"""experiments.slot_dynamics at tiny sizes, from object vectors (no SLATE needed)."""

import numpy as np
import pytest

from experiments import slot_dynamics


def test_object_vectors_change_in_one_slot_per_move_and_the_fit_is_recorded():
    result = slot_dynamics.main(["--obs", "state", "--preset", "quick", "--steps", "64",
                                 "--fit-steps", "10", "--set", "num_envs=4"])
    change = result["change"]
    assert change["transitions"] == 64
    # A failed move leaves every vector as it was; a move changes one object's vector only.
    assert change["copy_loss_static"] == 0.0
    assert change["top_slot_share_moving"] == pytest.approx(1.0)
    assert 0.0 < change["static_fraction"] < 1.0
    np.testing.assert_allclose(
        change["copy_loss"], (1 - change["static_fraction"]) * change["copy_loss_moving"],
        rtol=1e-5)
    assert change["share_of_static_in_copy_loss"] == 0.0
    fit = result["fit"]
    assert [row["fit_steps"] for row in fit] == list(range(1, 11))
    for row in fit:
        assert row["copy_loss_static"] == 0.0
        np.testing.assert_allclose(row["learned_fraction"],
                                   1 - row["transition_loss"] / row["transition_copy_loss"],
                                   rtol=1e-6)


@pytest.mark.parametrize("flag", [["--repeat", "3"], ["--fresh-scheme"]])
def test_frame_measurements_need_slots(flag, capsys):
    with pytest.raises(SystemExit):
        slot_dynamics.main(["--obs", "state", *flag])
    assert "it needs --obs slots, not --obs state" in capsys.readouterr().err


def test_chain_fg_ari_scores_first_frames_as_fresh_encodings():
    # The committed quick Navigation5x5 SLATE, 3 steps of 32 environments.
    result = slot_dynamics.main(["--preset", "quick", "--steps", "64", "--set", "num_envs=4",
                                 "--chain-ari", "3"])
    chain = result["chain_fg_ari"]
    assert chain["frames"] == 3 * 32
    first, later = chain["bins"]
    # An episode's first frame is encoded from the same fresh slots either way.
    assert first["ages"] == [0, 0] and first["frames"] == 32
    assert first["fg_ari_chained"] == first["fg_ari_fresh"]
    assert later["ages"] == [1, 4] and later["frames"] == 64
    for row in chain["bins"]:
        assert -1.0 <= row["fg_ari_chained"] <= 1.0 and -1.0 <= row["fg_ari_fresh"] <= 1.0
