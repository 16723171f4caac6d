"""SLATE modules at tiny sizes: shapes, pixel shuffle, Gumbel-softmax, causal decoder, slot
attention semantics, preprocessing, and the configuration presets."""

import dataclasses
import json

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import slate_support

from roca_jax.slate import (
    PAPER_TASKS,
    Slate,
    SlateConfig,
    SlotAttention,
    TokenDecoder,
    TorchGRUCell,
    encode,
    encode_jit,
    gumbel_softmax,
    init_params,
    make_model,
    make_slate_config,
    pixel_shuffle,
    position_ramps,
    preprocess,
)


def test_every_output_has_its_documented_shape():
    config = slate_support.config()
    images = jax.ShapeDtypeStruct((2, 16, 16, 3), jnp.float32)
    variables = jax.eval_shape(lambda: init_params(config, jax.random.key(0)))
    out = jax.eval_shape(
        lambda p, x: make_model(config).apply(
            p, x, 1.0, True, rngs={"gumbel": jax.random.key(2), "slots": jax.random.key(3),
                                   "dropout": jax.random.key(4)}),
        variables, images)
    shapes = {k: v.shape for k, v in out.items()}
    assert shapes == {"log_probs": (2, 4, 4, 8), "recon": (2, 16, 16, 3), "tokens": (2, 16),
                      "logits": (2, 16, 8), "slots": (2, 3, 8), "attention": (2, 3, 256)}
    assert out["tokens"].dtype == jnp.int32
    assert sorted(variables["params"]) == ["decoder", "dvae", "encoder", "slot_proj"]
    # The dVAE alone: 16x16 images -> 4x4 token log-probabilities -> 16x16 images.
    dvae = variables["params"]["dvae"]
    assert dvae["enc_layers_0"]["conv"]["kernel"].shape == (4, 4, 3, 8)  # 4x4 stride 4
    assert len([k for k in dvae if k.startswith("enc_layers")]) == 1  # no hidden 1x1 layer
    assert dvae["dec_up_1_3"]["conv"]["kernel"].shape == (1, 1, 8, 32)  # to 4 x channels
    assert dvae["dec_out"]["kernel"].shape == (1, 1, 8, 3)


def test_the_paper_model_has_the_paper_layers():
    config = make_slate_config("navigation5x5", "paper")
    variables = jax.eval_shape(lambda: init_params(config, jax.random.key(0)))["params"]
    dvae, enc, dec = variables["dvae"], variables["encoder"], variables["decoder"]
    assert len([k for k in dvae if k.startswith("enc_layers")]) == 7  # 4x4 conv + six 1x1
    assert dvae["enc_out"]["kernel"].shape == (1, 1, 64, 32)
    kernels = [dvae[k]["conv"]["kernel"].shape[:2] for k in
               ["dec_in"] + [f"dec_up_{i}_{j}" for i in range(2) for j in range(4)]]
    assert kernels == [(1, 1), (3, 3), (1, 1), (1, 1), (1, 1), (3, 3), (1, 1), (1, 1), (1, 1)]
    assert [enc["cnn"][f"block_{i}"]["conv"]["kernel"].shape for i in range(3)] == [
        (5, 5, 3, 64), (5, 5, 64, 64), (5, 5, 64, 64)]
    assert enc["cnn"]["conv_3"]["kernel"].shape == (5, 5, 64, 64)
    assert enc["cnn"]["pos_embed"]["kernel"].shape == (4, 64)
    assert enc["slot_mu"].shape == (1, 1, 64) and enc["slot_log_sigma"].shape == (1, 1, 64)
    assert enc["slot_attention"]["mlp_in"]["kernel"].shape == (64, 256)
    assert variables["slot_proj"]["kernel"].shape == (64, 128)
    assert sorted(k for k in dec if k.startswith("block")) == [f"block_{i}" for i in range(4)]
    assert dec["block_0"]["ffn_in"]["kernel"].shape == (128, 512)
    assert dec["positions"].shape == (1, 256, 128) and dec["bos"].shape == (1, 1, 128)
    assert dec["dictionary"]["embedding"].shape == (32, 128)
    assert dec["out"]["kernel"].shape == (128, 32)


def test_the_attention_is_sown_as_an_intermediate():
    config = slate_support.config()
    variables = jax.eval_shape(lambda: init_params(config, jax.random.key(0)))
    images = jax.ShapeDtypeStruct((2, 16, 16, 3), jnp.float32)
    (slots, attn), state = jax.eval_shape(
        lambda p, x: make_model(config).apply(p, x, method=Slate.encode,
                                              rngs={"slots": jax.random.key(0)},
                                              mutable=["intermediates"]),
        variables, images)
    sown = state["intermediates"]["encoder"]["slot_attention"]["attention"]
    assert len(sown) == 1 and sown[0].shape == attn.shape == (2, 3, 256)
    assert slots.shape == (2, 3, 8)


def test_encode_takes_uint8_frames_of_any_size_and_batch_dims():
    config, params = slate_support.config(), slate_support.params()
    frames = jax.random.randint(jax.random.key(0), (2, 3, 30, 30, 3), 0, 256).astype(jnp.uint8)
    slots, maps = encode_jit(params, frames, jax.random.key(1), config=config,
                             return_attention=True)
    assert slots.shape == (2, 3, 3, 8) and maps.shape == (2, 3, 3, 16, 16)
    np.testing.assert_allclose(maps.sum(axis=2), 1.0, rtol=1e-5)
    flat = encode_jit(params, frames.reshape(6, 30, 30, 3), jax.random.key(1), config=config)
    np.testing.assert_allclose(flat.reshape(2, 3, 3, 8), slots, rtol=1e-5, atol=1e-6)


def test_init_slots_replace_the_random_draw_and_fix_the_slot_order():
    config, params = slate_support.config(), slate_support.params()
    frames = jax.random.randint(jax.random.key(0), (6, 30, 30, 3), 0, 256).astype(jnp.uint8)
    a = encode_jit(params, frames, jax.random.key(1), config=config)
    b = encode_jit(params, frames, jax.random.key(2), config=config)
    assert not np.allclose(a, b)  # random initialisation depends on the key
    init = jax.random.normal(jax.random.key(3), (6, 3, 8))
    s1, m1 = encode_jit(params, frames, jax.random.key(1), init, config=config,
                        return_attention=True)
    s2, m2 = encode_jit(params, frames, jax.random.key(2), init, config=config,
                        return_attention=True)
    np.testing.assert_array_equal(s1, s2)  # the key is not used at all
    assert s1.shape == (6, 3, 8)
    # Slot attention is permutation-equivariant: permuted initial slots give the same slots
    # and maps in the permuted order, so the initial slots decide which slot is which.
    perm = np.array([2, 0, 1])
    s3, m3 = encode_jit(params, frames, jax.random.key(2), init[:, perm], config=config,
                        return_attention=True)
    np.testing.assert_allclose(s3, s1[:, perm], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(m3, m1[:, perm], rtol=1e-4, atol=1e-5)
    # Episode starts: rows flagged by reinit start from the random draw of the same key.
    reinit = np.array([True, False, True, False, False, True])
    s4 = encode_jit(params, frames, jax.random.key(1), init, config=config, reinit=reinit)
    np.testing.assert_allclose(s4[reinit], a[reinit], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s4[~reinit], s1[~reinit], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reinit and fresh only apply together with init_slots"):
        encode(params, frames, jax.random.key(1), config=config, reinit=reinit)
    with pytest.raises(ValueError, match="init_slots has shape"):
        encode(params, frames, None, init[:, :2], config=config)
    with pytest.raises(ValueError, match="needs a key"):
        encode(params, frames, None, config=config)


def test_pixel_shuffle_follows_torch_channel_order():
    x = np.arange(2 * 3 * 4 * 12).reshape(2, 3, 4, 12)  # C = 3 channels, r = 2
    out = np.asarray(pixel_shuffle(jnp.asarray(x), 2))
    assert out.shape == (2, 6, 8, 3)
    for b in range(2):
        for h in range(3):
            for w in range(4):
                for c in range(3):
                    for i in range(2):
                        for j in range(2):
                            assert out[b, 2 * h + i, 2 * w + j, c] == x[b, h, w, 4 * c + 2 * i + j]


def test_position_ramps_run_north_south_west_east():
    ramps = np.asarray(position_ramps(3, 5))
    assert ramps.shape == (3, 5, 4)
    np.testing.assert_allclose(ramps[0, 0], [1, 0, 1, 0])
    np.testing.assert_allclose(ramps[2, 4], [0, 1, 0, 1])
    np.testing.assert_allclose(ramps[1, 2], [0.5, 0.5, 0.5, 0.5])


def test_gumbel_softmax_samples_the_categorical_distribution():
    probs = np.array([0.5, 0.3, 0.2], np.float32)
    logp = jnp.log(jnp.asarray(probs))
    keys = jax.random.split(jax.random.key(0), 20_000)
    soft = jax.vmap(lambda k: gumbel_softmax(k, logp, 1.0))(keys)
    np.testing.assert_allclose(soft.sum(-1), 1.0, rtol=1e-5)
    freq = np.bincount(np.asarray(jnp.argmax(soft, -1)), minlength=3) / len(keys)
    np.testing.assert_allclose(freq, probs, atol=0.015)
    # A low temperature approaches the one-hot of the same noisy argmax.
    cold = gumbel_softmax(jax.random.key(5), logp, 0.01)
    warm = gumbel_softmax(jax.random.key(5), logp, 1.0)
    np.testing.assert_allclose(cold, jax.nn.one_hot(jnp.argmax(warm), 3), atol=1e-3)


def test_hard_gumbel_is_one_hot_forward_with_the_soft_gradient():
    logp = jnp.log(jnp.array([0.2, 0.7, 0.1]))
    weights = jnp.array([1.0, 2.0, 3.0])
    hard = gumbel_softmax(jax.random.key(1), logp, 0.5, hard=True)
    assert sorted(np.asarray(hard).tolist()) == [0.0, 0.0, 1.0]
    g_hard = jax.grad(lambda lp: gumbel_softmax(jax.random.key(1), lp, 0.5, True) @ weights)(logp)
    g_soft = jax.grad(lambda lp: gumbel_softmax(jax.random.key(1), lp, 0.5) @ weights)(logp)
    np.testing.assert_allclose(g_hard, g_soft, rtol=1e-5)


@pytest.fixture(scope="module")
def decoder():
    dec = TokenDecoder(vocab_size=8, num_tokens=6, d_model=8, num_blocks=2, num_heads=2,
                       dropout=0.5)
    tokens = jnp.array([[1, 2, 3, 4, 5, 6]]) % 8
    slots = jax.random.normal(jax.random.key(0), (1, 3, 8))
    return dec, dec.init(jax.random.key(1), tokens, slots), tokens, slots


def test_decoder_output_at_position_i_ignores_tokens_from_i_on(decoder):
    dec, params, tokens, slots = decoder
    base = dec.apply(params, tokens, slots)  # deterministic: no dropout
    assert base.shape == (1, 6, 8)
    for j in range(5):  # the last token is never an input
        changed = dec.apply(params, tokens.at[0, j].set((tokens[0, j] + 3) % 8), slots)
        # Position i predicts token i from BOS and tokens < i: token j reaches i > j only.
        np.testing.assert_allclose(changed[0, : j + 1], base[0, : j + 1], rtol=1e-6, atol=1e-6)
        assert not np.allclose(changed[0, j + 1], base[0, j + 1])
    other_slots = dec.apply(params, tokens, slots + 1.0)
    assert not np.allclose(other_slots[0, 0], base[0, 0])  # every position reads the slots


def test_decoder_dropout_acts_only_in_training(decoder):
    dec, params, tokens, slots = decoder
    evals = [dec.apply(params, tokens, slots, deterministic=True) for _ in range(2)]
    np.testing.assert_array_equal(evals[0], evals[1])
    train = [dec.apply(params, tokens, slots, deterministic=False,
                       rngs={"dropout": jax.random.key(k)}) for k in (3, 3, 4)]
    np.testing.assert_array_equal(train[0], train[1])  # reproducible from the key
    assert not np.allclose(train[0], train[2]) and not np.allclose(train[0], evals[0])


def test_slot_attention_keeps_slot_count_and_size():
    sa = SlotAttention(slot_size=4, mlp_hidden=4, num_iterations=2, num_heads=2)
    inputs = jax.random.normal(jax.random.key(0), (2, 10, 5))
    slots = jax.random.normal(jax.random.key(1), (2, 4, 4))
    params = sa.init(jax.random.key(2), inputs, slots)
    out, attn = sa.apply(params, inputs, slots)
    assert out.shape == (2, 4, 4) and attn.shape == (2, 4, 10)
    # Summed over heads, the joint softmax over (heads, slots) is one distribution per input.
    np.testing.assert_allclose(attn.sum(axis=1), 1.0, rtol=1e-5)


def test_implicit_slot_gradient_is_the_last_iterations_from_the_slots_before_it():
    # slot_grad="implicit": the same forward values; the gradient is that of one iteration
    # started from the (fixed) slots of the iterations before it, and reaches the initial
    # slots straight through.
    inputs = jax.random.normal(jax.random.key(0), (2, 10, 5))
    init = jax.random.normal(jax.random.key(1), (2, 3, 4))
    make = lambda n, implicit=False: SlotAttention(slot_size=4, mlp_hidden=8, num_iterations=n,
                                                   implicit_grad=implicit)
    params = make(3).init(jax.random.key(2), inputs, init)
    run = lambda n, implicit, x, z: make(n, implicit).apply(params, x, z)[0]
    np.testing.assert_array_equal(run(3, True, inputs, init), run(3, False, inputs, init))
    before_last = run(2, False, inputs, init)
    one = jax.grad(lambda x, z: jnp.sum(jnp.sin(run(1, False, x, z))), argnums=(0, 1))(
        inputs, before_last)
    implicit = jax.grad(lambda x, z: jnp.sum(jnp.sin(run(3, True, x, z))), argnums=(0, 1))(
        inputs, init)
    full = jax.grad(lambda x, z: jnp.sum(jnp.sin(run(3, False, x, z))), argnums=(0, 1))(
        inputs, init)
    for got, want, other in zip(implicit, one, full, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert not np.allclose(got, other, rtol=1e-3)
    with pytest.raises(ValueError, match="slot_grad='bogus' is not one of 'full', 'implicit'"):
        SlateConfig(slot_grad="bogus").validate()


def test_content_keys_see_no_position_and_default_keys_do():
    # slot_keys="content": slot attention's keys come from the CNN features before the
    # position embedding is added, so with one iteration (whose attention depends only on
    # the keys and the initial slots) changing the embedding's parameters leaves the
    # attention as it was. The paper's keys ("position") see it. Both share one parameter tree.
    images = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    rngs = {"slots": jax.random.key(1)}
    trees = {}
    for keys in ("position", "content"):
        config = dataclasses.replace(slate_support.config(), slot_keys=keys, num_iterations=1)
        model = make_model(config)
        params = init_params(config, jax.random.key(2))
        trees[keys] = jax.tree_util.tree_structure(params)
        moved = jax.tree_util.tree_map(lambda x: x, params)
        embed = moved["params"]["encoder"]["cnn"]["pos_embed"]
        # Random, not constant: the four ramps sum to 2 everywhere, and LayerNorm removes a
        # shift shared by every channel.
        embed["kernel"] = embed["kernel"] + jax.random.normal(jax.random.key(3),
                                                              embed["kernel"].shape)
        attention = [model.apply(p, images, method=model.encode, rngs=rngs)[1]
                     for p in (params, moved)]
        assert attention[0].shape == (2, config.num_slots, 16 * 16)
        if keys == "content":
            np.testing.assert_array_equal(attention[0], attention[1])
        else:
            assert float(jnp.abs(attention[0] - attention[1]).max()) > 1e-3
    assert trees["position"] == trees["content"]
    with pytest.raises(ValueError, match="slot_keys='where' is not one of"):
        SlateConfig(slot_keys="where").validate()


def test_column_token_order_feeds_the_decoder_the_transposed_grid():
    # token_order="columns": the decoder reads and predicts the dVAE's token grid column by
    # column. Same parameters and noise: the tokens are the raster-order ones transposed,
    # and the decoder, fed another sequence, gives other logits.
    images = jax.random.uniform(jax.random.key(0), (2, 16, 16, 3))
    rngs = {"slots": jax.random.key(1), "gumbel": jax.random.key(4)}
    base = slate_support.config()
    params = init_params(base, jax.random.key(2))
    out = {}
    for order in ("rows", "columns"):
        config = dataclasses.replace(base, token_order=order)
        assert (jax.tree_util.tree_structure(init_params(config, jax.random.key(2)))
                == jax.tree_util.tree_structure(params))
        out[order] = make_model(config).apply(params, images, 0.5, False, rngs=rngs)
    g = base.token_grid
    rows = np.asarray(out["rows"]["tokens"]).reshape(2, g, g)
    np.testing.assert_array_equal(np.asarray(out["columns"]["tokens"]),
                                  rows.transpose(0, 2, 1).reshape(2, g * g))
    assert (rows != rows.transpose(0, 2, 1)).any()  # a symmetric grid would prove nothing
    np.testing.assert_array_equal(out["rows"]["slots"], out["columns"]["slots"])
    assert float(jnp.abs(out["rows"]["logits"] - out["columns"]["logits"]).max()) > 1e-4
    with pytest.raises(ValueError, match="token_order='diagonal' is not one of"):
        SlateConfig(token_order="diagonal").validate()


def test_preprocess_resizes_uint8_to_unit_floats():
    frames = np.full((2, 50, 50, 3), 255, np.uint8)
    frames[:, :, :25] = 0
    x = np.asarray(preprocess(jnp.asarray(frames), 64))
    assert x.shape == (2, 64, 64, 3) and x.dtype == np.float32
    assert x.min() >= 0.0 and x.max() <= 1.0
    np.testing.assert_allclose(x[:, :, :28], 0.0, atol=1e-6)
    np.testing.assert_allclose(x[:, :, 36:], 1.0, atol=1e-6)
    same = np.asarray(preprocess(jnp.asarray(frames[:, :48, :48]), 48))
    np.testing.assert_array_equal(same, frames[:, :48, :48] / np.float32(255))


def test_paper_presets_follow_the_reference_table():
    c = make_slate_config("navigation5x5", "paper")
    got = (c.resolution, c.num_slots, c.slot_size, c.num_iterations, c.slot_mlp_hidden,
           c.vocab_size, c.d_model, c.num_frames)
    assert got == (64, 6, 64, 5, 256, 32, 128, 300_000)
    assert (c.cnn_channels, c.cnn_layers, c.cnn_kernel, c.dvae_channels, c.dvae_hidden_layers,
            c.decoder_blocks, c.decoder_heads, c.ffn_multiplier, c.dropout) == (
            64, 4, 5, 64, 6, 4, 4, 4, 0.1)
    assert (c.lr_dvae, c.lr_encoder, c.lr_decoder, c.lr_warmup_steps, c.lr_half_life,
            c.tau_start, c.tau_final, c.tau_steps, c.grad_clip, c.batch_size, c.epochs) == (
            3e-4, 1e-4, 3e-4, 30_000, 250_000, 1.0, 0.1, 30_000, 0.05, 32, 100)
    assert c.total_steps == 100 * 300_000 // 32
    assert make_slate_config("pushing_no_agent5x5").num_slots == 6
    ten = make_slate_config("Navigation10x10")
    assert (ten.resolution, ten.num_slots, ten.slot_size) == (96, 9, 64)
    reach = PAPER_TASKS["ObjectReaching"]
    assert (reach["resolution"], reach["num_slots"], reach["slot_size"], reach["num_iterations"],
            reach["slot_mlp_hidden"], reach["vocab_size"], reach["d_model"],
            reach["num_frames"]) == (64, 10, 192, 3, 192, 4096, 192, 1_000_000)


def test_config_errors_name_the_bad_value():
    with pytest.raises(ValueError, match="unknown preset 'fast'; known presets: paper, quick"):
        make_slate_config("navigation5x5", "fast")
    with pytest.raises(ValueError, match="unknown task 'navigation6x6'"):
        make_slate_config("navigation6x6")
    with pytest.raises(ValueError, match=r"unknown SLATE config fields \['slots'\]"):
        make_slate_config("navigation5x5", slots=4)
    with pytest.raises(ValueError, match="resolution=50 must be a multiple of 4"):
        make_slate_config("navigation5x5", resolution=50)
    with pytest.raises(ValueError, match="d_model=130 is not divisible by decoder_heads=4"):
        make_slate_config("navigation5x5", d_model=130)
    with pytest.raises(ValueError, match="num_slots=0 must be a positive integer"):
        make_slate_config("navigation5x5", num_slots=0)
    with pytest.raises(ValueError, match="target_tokens='mode' is not one of"):
        make_slate_config("navigation5x5", target_tokens="mode")
    with pytest.raises(ValueError, match="lr_dvae='fast' must be a number"):
        make_slate_config("navigation5x5", lr_dvae="fast")
    with pytest.raises(ValueError, match="conv_group_norm=0 must be true or false"):
        make_slate_config("navigation5x5", conv_group_norm=0)


def test_config_json_round_trip():
    c = make_slate_config("navigation3x3", "quick", slot_size=16, lr_encoder=2e-4)
    back = SlateConfig.from_json(c.to_json())
    assert back == c
    data = json.loads(c.to_json())
    data["bogus"] = 1
    with pytest.raises(ValueError, match=r"unknown SLATE config fields \['bogus'\]"):
        SlateConfig.from_json(json.dumps(data))
    assert {f.name for f in dataclasses.fields(SlateConfig)} == set(json.loads(c.to_json()))


def test_the_default_model_follows_the_ocrl_code():
    """No GroupNorm in conv blocks (conv with bias + ReLU), and the decoder's torch-default
    initialisation: dictionary N(0, 1), positions a standard normal cut at +-2, residual
    output projections at xavier gain (3 * blocks) ** -0.5, BOS xavier over fans d and d."""
    config = make_slate_config("navigation5x5", "paper")
    assert not config.conv_group_norm and config.decoder_variant == "ocrl"
    p = init_params(config, jax.random.key(0))["params"]
    block = p["encoder"]["cnn"]["block_0"]
    assert sorted(block) == ["conv"] and sorted(block["conv"]) == ["bias", "kernel"]
    assert sorted(p["dvae"]["enc_layers_0"]) == ["conv"]
    dec = p["decoder"]
    assert abs(float(np.std(dec["dictionary"]["embedding"])) - 1.0) < 0.05
    pos = np.asarray(dec["positions"])
    assert np.abs(pos).max() <= 2.0 and abs(pos.std() - 0.8796) < 0.02
    gain, d = 12 ** -0.5, 128
    # xavier-uniform with gain g on (fan_in, fan_out): std g * sqrt(2 / (fan_in + fan_out)).
    for name, shape in (("self_attn", (d, d)), ("cross_attn", (d, d))):
        w = np.asarray(dec["block_1"][name]["o"]["kernel"])
        assert w.shape == shape
        np.testing.assert_allclose(w.std(), gain * np.sqrt(2 / (2 * d)), rtol=0.05)
    np.testing.assert_allclose(np.asarray(dec["block_3"]["ffn_out"]["kernel"]).std(),
                               gain * np.sqrt(2 / (5 * d)), rtol=0.05)
    np.testing.assert_allclose(np.asarray(dec["block_0"]["self_attn"]["q"]["kernel"]).std(),
                               np.sqrt(2 / (2 * d)), rtol=0.05)  # gain 1 elsewhere
    bos = np.asarray(dec["bos"])
    assert np.abs(bos).max() <= np.sqrt(3 / d) and np.abs(bos).max() > 0.8 * np.sqrt(3 / d)
    legacy = init_params(make_slate_config("navigation5x5", "paper", decoder_variant="v1",
                                           conv_group_norm=True), jax.random.key(0))["params"]
    assert sorted(legacy["encoder"]["cnn"]["block_0"]) == ["conv", "norm"]
    assert float(np.std(legacy["decoder"]["positions"])) < 0.03


def test_the_ocrl_decoder_puts_the_first_normalised_input_in_the_residual_stream():
    tokens = jnp.array([[1, 2, 3, 4, 5, 6]]) % 8
    slots = jax.random.normal(jax.random.key(0), (1, 3, 8))
    outs = {}
    for variant in ("ocrl", "v1"):
        dec = TokenDecoder(vocab_size=8, num_tokens=6, d_model=8, num_blocks=1, num_heads=2,
                           dropout=0.0, variant=variant)
        params = dec.init(jax.random.key(1), tokens, slots)
        outs[variant] = (dec, params)
    dec, params = outs["ocrl"]
    # The same parameters through both variants: only the first block's residual differs,
    # so scaling the input embeddings (dictionary, BOS, positions) by 10 leaves the "ocrl"
    # output unchanged up to LayerNorm's epsilon, but not the "v1" one.
    scaled = jax.tree_util.tree_map_with_path(
        lambda path, x: x * 10.0 if any(getattr(k, "key", None) in ("dictionary", "bos",
                                                                       "positions")
                                        for k in path) else x, params)
    base, big = dec.apply(params, tokens, slots), dec.apply(scaled, tokens, slots)
    np.testing.assert_allclose(big, base, rtol=1e-3, atol=1e-3)
    v1 = TokenDecoder(vocab_size=8, num_tokens=6, d_model=8, num_blocks=1, num_heads=2,
                      dropout=0.0, variant="v1")
    assert not np.allclose(v1.apply(scaled, tokens, slots), v1.apply(params, tokens, slots),
                           rtol=1e-2, atol=1e-2)


def test_a_saved_config_without_the_new_fields_loads_the_model_it_trained():
    data = json.loads(make_slate_config("navigation3x3", "quick").to_json())
    del data["decoder_variant"], data["encoder_variant"]
    back = SlateConfig.from_json(json.dumps(data))
    assert back.decoder_variant == "v1"
    assert back.encoder_variant == "v1"
    with pytest.raises(ValueError, match="encoder_variant='x' is not one of 'ocrl', 'v1'"):
        make_slate_config("navigation5x5", encoder_variant="x")
    with pytest.raises(ValueError, match="decoder_variant='torch' is not one of 'ocrl', 'v1'"):
        make_slate_config("navigation5x5", decoder_variant="torch")


def test_torch_gru_cell_computes_torchs_gru_equations_from_joint_matrices():
    cell = TorchGRUCell(3)
    h = jnp.array([[0.5, -1.0, 0.25]])
    x = jnp.array([[1.0, 2.0]])
    params = cell.init(jax.random.key(0), h, x)["params"]
    w_ih, w_hh = np.asarray(params["w_ih"]), np.asarray(params["w_hh"])
    assert w_ih.shape == (2, 9) and w_hh.shape == (3, 9)
    # torch's orthogonal_ on the (3D, D) matrix: its D columns are orthonormal.
    np.testing.assert_allclose(w_hh @ w_hh.T, np.eye(3), atol=1e-5)
    assert np.abs(w_ih).max() <= np.sqrt(6 / (2 + 9))  # xavier over the joint matrix
    params = {**params, "b_ih": jnp.arange(9.0) / 10, "b_hh": -jnp.arange(9.0) / 20}
    new, out = cell.apply({"params": params}, h, x)
    gi = np.asarray(x) @ w_ih + np.arange(9.0) / 10
    gh = np.asarray(h) @ w_hh - np.arange(9.0) / 20
    sig = lambda v: 1 / (1 + np.exp(-v))
    r, z = sig(gi[:, :3] + gh[:, :3]), sig(gi[:, 3:6] + gh[:, 3:6])
    n = np.tanh(gi[:, 6:] + r * gh[:, 6:])
    np.testing.assert_allclose(new, (1 - z) * n + z * np.asarray(h), rtol=1e-5)
    np.testing.assert_array_equal(new, out)


def test_the_ocrl_encoder_uses_torchs_gru_and_position_embedding_init():
    p = init_params(make_slate_config("navigation5x5", "paper"), jax.random.key(0))["params"]
    enc = p["encoder"]
    assert sorted(enc["slot_attention"]["gru"]) == ["b_hh", "b_ih", "w_hh", "w_ih"]
    pos = enc["cnn"]["pos_embed"]
    for leaf in (pos["kernel"], pos["bias"]):  # torch's Conv2d default: +-1/sqrt(4)
        assert 0.4 < float(np.abs(leaf).max()) <= 0.5
    legacy = init_params(make_slate_config("navigation5x5", "paper", encoder_variant="v1"),
                         jax.random.key(0))["params"]["encoder"]
    assert sorted(legacy["slot_attention"]["gru"]) == ["hn", "hr", "hz", "in", "ir", "iz"]
    np.testing.assert_array_equal(legacy["cnn"]["pos_embed"]["bias"], 0.0)


def test_bfloat16_convolutions_keep_float32_parameters_and_outputs_close_to_float32():
    base = slate_support.config()
    half = base.replace(conv_dtype="bfloat16").validate()
    params = init_params(base, jax.random.key(0))
    # The same parameters serve both: conv_dtype changes the arithmetic, not the variables.
    assert jax.tree.structure(params) == jax.tree.structure(
        jax.eval_shape(lambda k: init_params(half, k), jax.random.key(0)))
    images = preprocess(slate_support.rollout()["frames"][:4], base.resolution)
    rngs = {"gumbel": jax.random.key(2), "slots": jax.random.key(3)}
    full_out = jax.jit(lambda p, x: make_model(base).apply(p, x, 1.0, False, rngs=rngs))(
        params, images)
    half_out = jax.jit(lambda p, x: make_model(half).apply(p, x, 1.0, False, rngs=rngs))(
        params, images)
    for name in ("log_probs", "recon", "logits", "slots", "attention"):
        assert half_out[name].dtype == jnp.float32, name
        a, b = np.asarray(full_out[name]), np.asarray(half_out[name])
        assert not np.array_equal(a, b), name  # bfloat16 arithmetic did happen
        # bfloat16 keeps 8 bits of mantissa: relative errors of about 1e-2
        assert np.abs(a - b).max() <= 0.05 * np.abs(a).max() + 1e-3, name
    convs = jax.make_jaxpr(lambda p, x: make_model(half).apply(p, x, 1.0, False, rngs=rngs))(
        params, images)
    dtypes = {str(e.outvars[0].aval.dtype) for e in convs.jaxpr.eqns
              if e.primitive.name == "conv_general_dilated"}
    assert dtypes == {"bfloat16"}
    with pytest.raises(ValueError, match="conv_dtype='float16' is not one of 'float32', "
                                         "'bfloat16'"):
        base.replace(conv_dtype="float16").validate()
    assert SlateConfig.from_json(base.to_json()).conv_dtype == "float32"


def test_one_hot_embed_is_nn_embed_with_a_gradient_free_of_scatters():
    from roca_jax.slate import OneHotEmbed

    tokens = jnp.array([[0, 3, 3, 1], [2, 2, 0, 3]])
    ours, flax_embed = OneHotEmbed(4, 5), nn.Embed(4, 5, embedding_init=nn.initializers.normal(1.0))
    params = ours.init(jax.random.key(0), tokens)
    assert jax.tree.map(jnp.shape, params) == {"params": {"embedding": (4, 5)}}
    np.testing.assert_array_equal(params["params"]["embedding"],
                                  flax_embed.init(jax.random.key(0), tokens)["params"]["embedding"])
    np.testing.assert_array_equal(ours.apply(params, tokens), flax_embed.apply(params, tokens))
    weights = jnp.arange(40.0).reshape(2, 4, 5)

    def loss(module, p):
        return jnp.sum(module.apply(p, tokens) * weights)

    grad = jax.grad(lambda p: loss(ours, p))(params)["params"]["embedding"]
    np.testing.assert_allclose(grad, jax.grad(lambda p: loss(flax_embed, p))(params)["params"]
                               ["embedding"], rtol=1e-6)
    np.testing.assert_allclose(grad[3], weights[0, 1] + weights[0, 2] + weights[1, 3])
    program = str(jax.make_jaxpr(jax.grad(lambda p: loss(ours, p)))(params))
    assert "gather" not in program and "scatter" not in program
