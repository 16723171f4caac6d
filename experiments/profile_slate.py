"""Where the time of a SLATE pre-training step goes, piece by piece:

    python -m experiments.profile_slate [--task navigation5x5] [--preset paper]
        [--batch-size 32] [--set FIELD=VALUE ...] [--iters 20] [--repeats 3]
        [--nondeterministic] [--out experiments/results/profile_slate_<device>.json]

Each piece runs ``--iters`` times in one compiled ``lax.scan`` (so that a call's dispatch does
not count), on start frames of the task's environment, with the parameters of a fresh model:

- ``step``: the whole training step (:func:`roca_jax.pretrain.slate_step`: loss, gradients,
  clipping and the four Adams), as pre-training runs it;
- ``loss_forward``: the loss alone, no gradients;
- ``dvae``: the dVAE's encoder, Gumbel-softmax and decoder with the reconstruction MSE,
  forward and backward;
- ``cnn``: the slot encoder's full-resolution CNN with its position embedding, forward and
  backward (a sum of squares of its output as the loss);
- ``slot_attention``: slot attention's iterations on CNN-sized inputs, forward and backward;
- ``decoder``: the transformer decoder on tokens and slots with its cross-entropy, forward and
  backward;
- ``optimizer``: clipping and the Adams on gradients of the parameters' shape.

A piece that is not ``step`` or ``loss_forward`` takes a tiny step along its gradient, so that
each iteration depends on the one before and nothing is optimised away. It prints
milliseconds per iteration, the matrix products' and convolutions' GFLOP counted from the
jaxpr and the TFLOP/s that makes, and the share of ``step`` each piece takes (the pieces
need not sum to it: XLA fuses across their borders in the whole step), and writes them as
JSON.
"""

from __future__ import annotations

import argparse
import datetime
import sys

import jax
import jax.numpy as jnp

from experiments.bench_slate import start_frames
from experiments.common import matmul_flops, time_call, write_result
from roca_jax.cli import add_nondeterministic_argument, parse_overrides, request_gpu_determinism
from roca_jax.pretrain import slate_step
from roca_jax.slate import (
    DVAE,
    CNNEncoder,
    SlotAttention,
    TokenDecoder,
    gumbel_softmax,
    init_params,
    make_slate_config,
    preprocess,
)
from roca_jax.slate_losses import gumbel_temperature, make_optimizer, slate_loss

PIECES = ("step", "loss_forward", "dvae", "cnn", "slot_attention", "decoder", "optimizer")


def _nudge(params, grads):
    return jax.tree.map(lambda p, g: p - 1e-9 * g, params, grads)


def pieces(config, frames: jax.Array) -> dict:
    """``name -> (fn(carry, key) -> carry, carry)``: one iteration of each piece and the
    state it starts from. ``frames``: uint8 ``[B, H, W, 3]``."""
    c = config
    params = init_params(c, jax.random.key(c.seed))
    p = params["params"]
    opt = make_optimizer(c)
    images = preprocess(frames, c.resolution)
    b = images.shape[0]
    ocrl = c.encoder_variant == "ocrl"
    conv_dtype = jnp.dtype(c.conv_dtype)
    step0 = jnp.zeros((), jnp.int32)

    def step(state, key):
        params, opt_state = state
        params, opt_state, _ = slate_step(params, opt_state, frames, key, c, step0)
        return params, opt_state

    def loss_forward(total, key):
        loss, _ = slate_loss(params, {"frames": frames}, key, c, step0)
        return total + loss

    dvae = DVAE(c.vocab_size, c.dvae_channels, c.dvae_hidden_layers, c.conv_group_norm,
                conv_dtype)
    tau = gumbel_temperature(step0, c)

    def dvae_piece(q, key):
        def loss(q):
            log_probs = dvae.apply({"params": q}, images, method=DVAE.encode)
            z = gumbel_softmax(key, log_probs, tau, c.hard_gumbel)
            recon = dvae.apply({"params": q}, z, method=DVAE.decode)
            return jnp.sum(jnp.square(images - recon)) / b
        return _nudge(q, jax.grad(loss)(q))

    cnn = CNNEncoder(c.cnn_channels, c.cnn_layers, c.cnn_kernel, c.conv_group_norm,
                     torch_pos_init=ocrl, dtype=conv_dtype)

    def cnn_piece(q, key):
        del key
        return _nudge(q, jax.grad(lambda q: jnp.sum(jnp.square(
            cnn.apply({"params": q}, images))) / b)(q))

    attention = SlotAttention(c.slot_size, c.slot_mlp_hidden, c.num_iterations, c.slot_heads,
                              c.slot_epsilon, torch_gru=ocrl,
                              implicit_grad=c.slot_grad == "implicit")
    inputs = jax.random.normal(jax.random.key(1), (b, c.resolution ** 2, c.cnn_channels))

    def attention_piece(q, key):
        slots = jax.random.normal(key, (b, c.num_slots, c.slot_size))
        return _nudge(q, jax.grad(lambda q: jnp.sum(jnp.square(
            attention.apply({"params": q}, inputs, slots)[0])) / b)(q))

    decoder = TokenDecoder(c.vocab_size, c.token_grid ** 2, c.d_model, c.decoder_blocks,
                           c.decoder_heads, c.ffn_multiplier, c.dropout, c.decoder_variant)
    tokens = jax.random.randint(jax.random.key(2), (b, c.token_grid ** 2), 0, c.vocab_size)
    slot_inputs = jax.random.normal(jax.random.key(3), (b, c.num_slots, c.d_model))

    def decoder_piece(q, key):
        def loss(q):
            logits = decoder.apply({"params": q}, tokens, slot_inputs, deterministic=False,
                                   rngs={"dropout": key})
            log_probs = jax.nn.log_softmax(logits, axis=-1)
            return -jnp.sum(log_probs * jax.nn.one_hot(tokens, c.vocab_size)) / b
        return _nudge(q, jax.grad(loss)(q))

    def optimizer_piece(state, key):
        params, opt_state = state
        grads = jax.tree.map(lambda x: jnp.full_like(x, 1e-3), params)
        updates, opt_state = opt.update(grads, opt_state, params)
        return jax.tree.map(lambda a, u: a + u, params, updates), opt_state

    return {
        "step": (step, (params, opt.init(params))),
        "loss_forward": (loss_forward, jnp.zeros(())),
        "dvae": (dvae_piece, p["dvae"]),
        "cnn": (cnn_piece, p["encoder"]["cnn"]),
        "slot_attention": (attention_piece, p["encoder"]["slot_attention"]),
        "decoder": (decoder_piece, p["decoder"]),
        "optimizer": (optimizer_piece, (params, opt.init(params))),
    }


def scanned(fn, iters: int):
    def run(carry, key):
        return jax.lax.scan(lambda c, k: (fn(c, k), None), carry,
                            jax.random.split(key, iters))[0]
    return jax.jit(run)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="navigation5x5")
    parser.add_argument("--preset", default="paper", choices=("paper", "quick"))
    parser.add_argument("--batch-size", type=int, default=None,
                        help="default: the preset's batch size")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--pieces", nargs="+", default=list(PIECES), choices=PIECES)
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    add_nondeterministic_argument(parser, benchmark=True)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.iters < 1 or args.repeats < 1:
        parser.error(f"--iters={args.iters} and --repeats={args.repeats} must be at least 1")
    deterministic = request_gpu_determinism(not args.nondeterministic)
    overrides = parse_overrides(args.set, parser.error)
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    try:
        config = make_slate_config(args.task, args.preset, **overrides)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
    frames = jnp.asarray(start_frames(config.task, config.batch_size))
    table = pieces(config, frames)
    rows = {}
    for name in args.pieces:
        fn, carry = table[name]
        run = scanned(fn, args.iters)
        key = jax.random.key(0)
        first, median = time_call(run, carry, key, repeats=args.repeats)
        gflop = matmul_flops(fn, carry, key) / 1e9
        ms = 1e3 * median / args.iters
        rows[name] = {"ms": ms, "first_call_s": first, "products_gflop": gflop,
                      "products_tflop_per_s": gflop / ms}
        print(f"{name:>15}: {ms:8.3f} ms  {gflop:8.2f} GFLOP of products  "
              f"{gflop / ms:7.2f} TFLOP/s  (first call {first:.1f} s)", flush=True)
    if "step" in rows:
        for row in rows.values():
            row["share_of_step"] = row["ms"] / rows["step"]["ms"]
        print("share of step: " + ", ".join(f"{k} {v['share_of_step']:.2f}"
                                            for k, v in rows.items()))
    result = {
        "benchmark": "profile_slate", "task": config.task, "preset": args.preset,
        "overrides": overrides, "batch_size": config.batch_size, "iters": args.iters,
        "repeats": args.repeats, "device": jax.devices()[0].device_kind,
        "backend": jax.default_backend(), "deterministic_gpu": deterministic,
        "jax": jax.__version__, "python": sys.version.split()[0],
        "date": datetime.date.today().isoformat(),
        "command": "python -m experiments.profile_slate " + " ".join(
            sys.argv[1:] if argv is None else argv),
        "pieces": rows,
    }
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
