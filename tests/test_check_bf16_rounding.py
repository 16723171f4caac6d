"""experiments.check_bf16_rounding: the old last layer is rounded to bf16 when XLA may not
skip roundings, and the current MLP's output never is."""

from experiments.check_bf16_rounding import measure


def test_the_old_layer_rounds_and_the_current_one_does_not():
    results = measure(width=8, batch=256)
    for out_dim in (1, 6):
        old, current = results[f"old_mlp_out{out_dim}"], results[f"current_mlp_out{out_dim}"]
        assert old["share_on_bf16_grid_without_excess_precision"] == 1.0
        for share in current.values():
            assert share < 0.05, current
