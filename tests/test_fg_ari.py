"""FG-ARI: values worked out by hand, agreement with two independent numpy formulas on random
labelings, jit and batching, and the slot-tracking helpers."""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from roca_jax.fg_ari import (
    fg_ari,
    majority_slots,
    mean_fg_ari,
    object_binding,
    ocrl_ari,
    slot_stability,
    touching_matrix,
    touching_pairs,
)
from roca_jax.slate import attention_labels


def ari(pred, true, num_pred=4, num_true=4):
    return float(fg_ari(jnp.asarray([pred]), jnp.asarray([true]), num_pred, num_true)[0])


def test_a_perfect_segmentation_scores_one_whatever_the_label_names():
    true = [1, 1, 2, 2, 3, 3]
    assert ari([0, 0, 1, 1, 2, 2], true) == pytest.approx(1.0)
    assert ari([2, 2, 0, 0, 3, 3], true) == pytest.approx(1.0)


def test_background_pixels_are_not_counted():
    # The two background pixels (id 0) are predicted in every way; only ids 1, 2 count.
    assert ari([3, 0, 1, 1, 2, 2], [0, 0, 1, 1, 2, 2]) == pytest.approx(1.0)
    assert ari([1, 2, 1, 1, 2, 2], [0, 0, 1, 1, 2, 2]) == pytest.approx(1.0)


def test_hand_worked_partial_case_is_12_over_37():
    # true [a a a b b b], pred [x x y y y y]: table [[2, 1], [0, 3]];
    # index = C(2,2) + C(3,2) = 4; rows 3, 3 -> 6 pairs; cols 2, 4 -> 7 pairs; C(6,2) = 15;
    # expected = 6 * 7 / 15 = 2.8; max = 6.5; ARI = 1.2 / 3.7 = 12/37.
    value = ari([0, 0, 1, 1, 1, 1], [1, 1, 1, 2, 2, 2])
    assert value == pytest.approx(float(Fraction(12, 37)), abs=1e-6)


def test_hand_worked_zero_and_negative_cases():
    # table [[2, 0], [1, 1]]: index 1 = expected 2 * 3 / 6 -> 0.
    assert ari([0, 0, 0, 1], [1, 1, 2, 2]) == pytest.approx(0.0, abs=1e-7)
    # Every pair split differently: index 0, expected 2/3, max 2 -> (0 - 2/3) / (4/3) = -1/2.
    assert ari([0, 1, 0, 1], [1, 1, 2, 2]) == pytest.approx(-0.5, abs=1e-6)
    # One object split in halves: the true side has a single cluster -> 0.
    assert ari([0, 0, 1, 1], [1, 1, 1, 1]) == pytest.approx(0.0, abs=1e-7)


def test_degenerate_cases():
    assert ari([2, 2, 2], [1, 1, 1]) == pytest.approx(1.0)  # one cluster on both sides
    assert np.isnan(ari([0, 1, 2], [0, 0, 1]))  # a single foreground pixel: no pair
    assert np.isnan(ari([0, 1, 2], [0, 0, 0]))
    values = jnp.array([0.5, jnp.nan, 1.0])
    assert float(mean_fg_ari(values)) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="differ"):
        fg_ari(jnp.zeros((1, 4), int), jnp.zeros((1, 5), int), 2, 2)


def contingency_ari(pred, true):
    """The standard formula, from a contingency table built with np.unique."""
    fg = true != 0
    pred, true = pred[fg], true[fg]
    _, t = np.unique(true, return_inverse=True)
    _, p = np.unique(pred, return_inverse=True)
    table = np.zeros((t.max() + 1, p.max() + 1), np.int64)
    np.add.at(table, (t, p), 1)

    def comb2(x):
        return x * (x - 1) // 2

    index = comb2(table).sum()
    sa, sb, n = comb2(table.sum(1)).sum(), comb2(table.sum(0)).sum(), table.sum()
    expected = Fraction(int(sa) * int(sb), int(comb2(n)))
    maximum = Fraction(int(sa + sb), 2)
    if maximum == expected:
        return 1.0
    return float((index - expected) / (maximum - expected))


def pair_counting_ari(pred, true):
    """The same index from explicit pair counts (Hubert and Arabie's 2x2 form)."""
    fg = true != 0
    pred, true = pred[fg], true[fg]
    i, j = np.triu_indices(len(true), 1)
    same_t, same_p = true[i] == true[j], pred[i] == pred[j]
    n11 = int(np.sum(same_t & same_p))
    n10 = int(np.sum(same_t & ~same_p))
    n01 = int(np.sum(~same_t & same_p))
    n00 = int(np.sum(~same_t & ~same_p))
    den = (n11 + n01) * (n01 + n00) + (n11 + n10) * (n10 + n00)
    return 1.0 if den == 0 else 2.0 * (n11 * n00 - n01 * n10) / den


def test_random_labelings_agree_with_two_independent_numpy_formulas():
    rng = np.random.default_rng(0)
    batch, pixels = 40, 60
    true = rng.integers(0, 5, (batch, pixels))
    pred = rng.integers(0, 4, (batch, pixels))
    # Half the images: predictions correlated with the truth, so values spread over [0, 1].
    pred[::2] = np.where(rng.random((batch // 2, pixels)) < 0.7, true[::2] % 4, pred[::2])
    ours = np.asarray(jax.jit(fg_ari, static_argnums=(2, 3))(jnp.asarray(pred),
                                                             jnp.asarray(true), 4, 5))
    table = np.array([contingency_ari(p, t) for p, t in zip(pred, true, strict=True)])
    pairs = np.array([pair_counting_ari(p, t) for p, t in zip(pred, true, strict=True)])
    np.testing.assert_allclose(table, pairs, atol=1e-12)
    np.testing.assert_allclose(ours, table, atol=2e-5)
    assert ours[::2].mean() > 0.3 and abs(ours[1::2].mean()) < 0.05


def test_images_are_scored_independently_and_shapes_may_be_2d():
    true = np.array([[[1, 1], [2, 2]], [[1, 2], [1, 2]]])
    pred = np.array([[[0, 0], [1, 1]], [[0, 0], [1, 1]]])
    values = np.asarray(fg_ari(jnp.asarray(pred), jnp.asarray(true), 2, 3))
    np.testing.assert_allclose(values, [1.0, -0.5], atol=1e-6)


def test_attention_argmax_is_upsampled_to_image_resolution():
    attention = np.zeros((1, 2, 2, 2), np.float32)
    attention[0, 0, :, 0] = 1.0  # slot 0 owns the left column, slot 1 the right one
    attention[0, 1, :, 1] = 1.0
    labels = np.asarray(attention_labels(jnp.asarray(attention), 4, 6))
    np.testing.assert_array_equal(labels[0], [[0, 0, 0, 1, 1, 1]] * 4)


def test_majority_slot_and_stability_of_objects():
    ids_t = np.array([[0, 1, 1, 1, 2, 2]])
    lab_t = np.array([[2, 0, 0, 1, 1, 1]])  # object 1 -> slot 0 (2 of 3), object 2 -> slot 1
    slot, present = majority_slots(jnp.asarray(lab_t), jnp.asarray(ids_t), 3, 4)
    assert np.asarray(present).tolist() == [[False, True, True, False]]
    assert np.asarray(slot)[0, 1:3].tolist() == [0, 1]
    ids_n = np.array([[1, 1, 0, 0, 2, 3]])
    lab_n = np.array([[0, 0, 2, 2, 0, 1]])  # object 1 stays on 0, object 2 moves to slot 0
    kept, tracked = slot_stability(jnp.asarray(lab_t), jnp.asarray(ids_t), jnp.asarray(lab_n),
                                   jnp.asarray(ids_n), 3, 4)
    assert float(kept[0]) == 1.0 and float(tracked[0]) == 2.0  # object 3 is new: not tracked


def test_object_binding_tells_split_objects_from_merged_ones():
    # image 0: object 1 split 3/4 on slot 0, 1/4 on slot 2; object 2 whole on slot 1
    # image 1: objects 1 and 2 both whole on slot 0 (merged), object 3 half on 1, half on 2
    ids = np.array([[0, 1, 1, 1, 1, 2, 2, 0],
                    [1, 1, 2, 2, 3, 3, 0, 0]])
    lab = np.array([[2, 0, 0, 0, 2, 1, 1, 0],
                    [0, 0, 0, 0, 1, 2, 1, 1]])
    purity, shared, objects = (np.asarray(x).tolist() for x in object_binding(
        jnp.asarray(lab), jnp.asarray(ids), 3, 4))
    assert purity == [0.75 + 1.0, 1.0 + 1.0 + 0.5]
    assert shared == [0.0, 2.0] and objects == [2.0, 3.0]
    # no object at all: nothing counted
    empty = object_binding(jnp.zeros((1, 4), jnp.int32), jnp.zeros((1, 4), jnp.int32), 3, 4)
    assert [float(x[0]) for x in empty] == [0.0, 0.0, 0.0]


def test_touching_pairs_counts_each_pair_of_neighbouring_objects_once():
    ids = np.array([[[1, 1, 2, 0],    # image 0: 1-2 touch (row 0), 2-3 touch (column 2);
                     [0, 0, 3, 0],    # 1 and 3 meet only diagonally, 4 is alone
                     [4, 0, 0, 0]],
                    [[1, 0, 2, 0],    # image 1: background between every pair
                     [0, 0, 0, 0],
                     [3, 0, 4, 4]],
                    [[1, 2, 3, 4],    # image 2: a row of four, 1-2, 2-3, 3-4, and 1 under 4
                     [0, 0, 0, 1],
                     [0, 0, 0, 0]]])
    assert np.asarray(touching_pairs(jnp.asarray(ids), 5)).tolist() == [2, 0, 4]
    # an object next to itself is no pair, and background is no object
    assert int(touching_pairs(jnp.ones((1, 3, 3), jnp.int32), 2)[0]) == 0
    # another background id: id 0 becomes an object, touching 1, 2 and 3 in image 0 (and 4,
    # now the background, is no longer counted)
    assert int(touching_pairs(jnp.asarray(ids[:1]), 5, background=4)[0]) == 5
    with pytest.raises(ValueError, match=r"\[B, H, W\], got shape \(3, 4\)"):
        touching_pairs(jnp.asarray(ids[0]), 5)
    # The matrix behind the count: image 0's touching ids, the background among them.
    touch = np.asarray(touching_matrix(jnp.asarray(ids[:1]), 5))[0]
    assert touch.tolist() == (touch.T).tolist() and not touch.diagonal().any()
    assert sorted((i, j) for i, j in zip(*np.nonzero(touch), strict=True) if i < j) == [
        (0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3)]


def all_pixel_ari(pred, true):
    """contingency_ari over every pixel (nothing is background)."""
    return contingency_ari(np.asarray(pred), np.asarray(true) + 1)


def test_ocrl_ari_of_unsaturated_attention_is_the_foreground_split_alone():
    # true [bg bg a a b b]; any attention below 1.0 sends every foreground pixel to the mask
    # channel: pred [0 0 K K K K]. Table rows (2), (2), (2) over columns 0 and K (2, 4):
    # index 3, expected 3 * 7 / 15 = 1.4, max 5 -> (3 - 1.4) / (5 - 1.4) = 4/9.
    true = jnp.asarray([[0, 0, 1, 1, 2, 2]])
    binding = np.array([[[0.9, 0.9, 0.99, 0.99, 0.0, 0.0],  # slot 0: object a
                         [0.1, 0.1, 0.01, 0.01, 0.99, 0.99],  # slot 1: object b
                         [0.0, 0.0, 0.0, 0.0, 0.01, 0.01]]], np.float32)
    uniform = np.full((1, 3, 6), 1 / 3, np.float32)  # binds nothing
    for attention in (binding, uniform):
        value = float(ocrl_ari(jnp.asarray(attention), true, 3)[0])
        assert value == pytest.approx(4 / 9, abs=1e-6)
    # FG-ARI tells them apart: 1 for the binding slots, 0 for one slot holding everything.
    assert ari(binding[0].argmax(0), true[0]) == pytest.approx(1.0)
    assert ari(uniform[0].argmax(0), true[0]) == pytest.approx(0.0, abs=1e-7)


def test_ocrl_ari_counts_slots_only_where_attention_is_exactly_one():
    # One-hot attention ties with the mask channel and the first maximum (the slot) wins:
    # pred [0 0 1 1 2 2], a perfect segmentation with background given.
    true = jnp.asarray([[0, 0, 1, 1, 2, 2]])
    one_hot = np.asarray(jax.nn.one_hot(jnp.asarray([0, 0, 1, 1, 2, 2]), 3).T[None])
    assert float(ocrl_ari(jnp.asarray(one_hot), true, 3)[0]) == pytest.approx(1.0)
    # With object a on slot 0 the background (slot 0 too) absorbs it: the same 4/9.
    merged = np.asarray(jax.nn.one_hot(jnp.asarray([0, 0, 0, 0, 2, 2]), 3).T[None])
    assert float(ocrl_ari(jnp.asarray(merged), true, 3)[0]) == pytest.approx(4 / 9, abs=1e-6)
    with pytest.raises(ValueError, match="attention shape"):
        ocrl_ari(jnp.zeros((1, 3, 5)), true, 3)


def test_ocrl_ari_matches_the_recipe_written_in_numpy():
    rng = np.random.default_rng(1)
    batch, k, pixels = 12, 4, 50
    true = rng.integers(0, 4, (batch, pixels))
    logits = rng.normal(size=(batch, k, pixels)) * 3
    attention = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    hard = rng.random((batch, pixels)) < 0.3  # a third of the pixels saturated exactly
    attention = np.where(hard[:, None], np.eye(k)[logits.argmax(1)].transpose(0, 2, 1),
                         attention).astype(np.float32)
    ours = np.asarray(jax.jit(ocrl_ari, static_argnums=2)(jnp.asarray(attention),
                                                         jnp.asarray(true), 4))
    fg = (true != 0).astype(np.float32)
    channels = np.concatenate([attention * fg[:, None], fg[:, None]], 1)
    expected = [all_pixel_ari(np.argmax(c, 0), t) for c, t in zip(channels, true, strict=True)]
    np.testing.assert_allclose(ours, expected, atol=2e-5)
