"""experiments.slot_layout: object centres and pair distances by hand, and a tiny SLATE."""

import json

import numpy as np
import pytest

from experiments import slot_layout


def test_centres_by_hand():
    ids = np.array([[[1, 1, 0], [0, 0, 0], [0, 0, 2]]])
    c = slot_layout.centres(ids, 4)
    assert c.shape == (1, 4, 2)
    assert c[0, 1].tolist() == [0.0, 0.5] and c[0, 2].tolist() == [2.0, 2.0]
    assert np.isnan(c[0, 3]).all()  # id 3 is not in the image


def test_pair_layout_by_hand():
    # ids 1 and 2 share slot 0, id 3 has slot 1; id 0 (background) is never present
    slot = np.array([[0, 0, 0, 1]])
    present = np.array([[False, True, True, True]])
    centre = np.array([[[0.0, 0.0], [0.0, 0.0], [1.0, 10.0], [5.0, 5.0]]])
    out = slot_layout.pair_layout(slot, present, centre)
    assert out["pairs"] == 3 and out["sharing"] == 1
    assert out["share_of_pairs_sharing_a_slot"] == pytest.approx(1 / 3)
    assert out["pairs_sharing_a_slot"] == {"dy": 1.0, "dx": 10.0, "dx_over_dy": 10.0}
    every = out["all_pairs"]  # dy 1, 5, 4 and dx 10, 5, 5
    assert every["dy"] == pytest.approx(10 / 3) and every["dx"] == pytest.approx(20 / 3)
    assert every["dx_over_dy"] == pytest.approx(2.0)
    # no pair shares a slot: the sharing means are absent, not zero
    none = slot_layout.pair_layout(np.array([[0, 1, 2, 3]]), present, centre)
    assert none["sharing"] == 0 and none["pairs_sharing_a_slot"]["dy"] is None


def test_main_on_the_tiny_test_slate(tmp_path, capsys):
    out = tmp_path / "layout.json"
    result = slot_layout.main(["--run-dirs", "tests/data/slate_navigation5x5_quick_v1",
                               "--frames", "16", "--data-root", str(tmp_path / "data"),
                               "--out", str(out)])
    (run,) = result["runs"]
    assert run["frames"] == 16 and run["num_slots"] == 6
    # Navigation5x5 frames hold 5 objects: 10 pairs each
    assert run["pairs"] == 160 and 0 <= run["sharing"] <= run["pairs"]
    assert json.loads(out.read_text())["runs"][0]["pairs"] == 160
    assert "16 frames, 160 object pairs" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        slot_layout.main(["--run-dirs", "tests/data/slate_navigation5x5_quick_v1",
                          "--frames", "0"])
